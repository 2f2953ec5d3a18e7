within LapSim.Components;
model Gearbox "Stepped gearbox: ratio selected by the gear input, 0 is neutral"
  extends LapSim.Interfaces.PartialRotationalTwoPort;
  parameter Real ratios[6](each unit = "1") "Ratio input speed / output speed of gears 1..6";
  input LapSim.Types.GearIndex engaged_gear "Engaged gear, 0 neutral, 1..6 (a Real holding an integer)";
  LapSim.Types.Ratio ratio "Ratio of the engaged gear";
equation
  ratio = if engaged_gear < 0.5 then 0 elseif engaged_gear < 1.5 then ratios[1] elseif engaged_gear < 2.5 then ratios[2]
    elseif engaged_gear < 3.5 then ratios[3] elseif engaged_gear < 4.5 then ratios[4] elseif engaged_gear < 5.5 then ratios[5]
    else ratios[6];
  port_a.w = ratio * port_b.w;
  port_b.tau = -ratio * port_a.tau;
  annotation(Documentation(info="<html><p>Stepped gearbox; the gear input selects the ratio i (0 is neutral, i = 0): <pre>w_a = i(gear) w_b
tau_b = -i(gear) tau_a</pre></p></html>"));
end Gearbox;
