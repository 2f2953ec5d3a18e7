within LapSim.Components;
model Gearbox "Stepped gearbox: ratio selected by the gear input, 0 is neutral"
  extends LapSim.Interfaces.PartialRotationalTwoPort;
  parameter Real ratios[6](each unit = "1") "Ratio input speed / output speed of gears 1..6";
  input LapSim.Types.GearIndex gear "Engaged gear, 0 neutral, 1..6 (a Real holding an integer)";
  LapSim.Types.Ratio ratio "Ratio of the engaged gear";
equation
  ratio = if gear < 0.5 then 0 elseif gear < 1.5 then ratios[1] elseif gear < 2.5 then ratios[2]
    elseif gear < 3.5 then ratios[3] elseif gear < 4.5 then ratios[4] elseif gear < 5.5 then ratios[5]
    else ratios[6];
  port_a.w = ratio * port_b.w;
  port_b.tau = -ratio * port_a.tau;
end Gearbox;
