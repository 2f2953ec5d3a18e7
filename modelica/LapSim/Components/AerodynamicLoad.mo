within LapSim.Components;
model AerodynamicLoad "Aerodynamic drag on the airspeed, with wind, and the downforce it carries"
  extends LapSim.Interfaces.PartialTranslationalResistance;
  parameter LapSim.Types.Density rho "Air density";
  parameter LapSim.Types.Ratio cd "Drag coefficient";
  parameter LapSim.Types.Area area "Frontal area";
  parameter LapSim.Types.Area cl_area = 0 "Downforce coefficient times area, ClA";
  parameter LapSim.Types.Velocity wind = 0 "Wind speed over ground";
  parameter Real wind_from(unit = "rad") = 0 "Direction the wind blows from, measured like the heading";
  input Real travel_heading(unit = "rad") "Direction of travel";
  LapSim.Types.Velocity airspeed "Airspeed along the car: v plus the head-wind component (textbook Eq. 4.5)";
  LapSim.Types.Force downforce "Aerodynamic downforce 1/2 rho ClA v_air^2";
equation
  airspeed = port.v + wind * cos(travel_heading - wind_from);
  f_resist = 0.5 * rho * cd * area * airspeed * abs(airspeed);
  downforce = 0.5 * rho * cl_area * airspeed ^ 2;
  annotation(Documentation(info="<html><p>Drag on the airspeed, with wind, and the downforce it carries (textbook Eq. 4.5): <pre>v_air = v + v_wind cos(heading - wind_from)
F_d = 1/2 rho C_d A v_air |v_air|
F_down = 1/2 rho C_l A v_air^2</pre></p></html>"));
end AerodynamicLoad;
