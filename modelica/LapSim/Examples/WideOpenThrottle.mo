within LapSim.Examples;
model WideOpenThrottle "Standing start at wide-open throttle, shifting up by road speed"
  parameter Real shift_speeds[5](each unit = "m/s") = {15.5, 22.1, 28.7, 35.8, 43.0} "Road speeds of the upshifts 1-2 .. 5-6";
  LapSim.Types.GearIndex selected_gear = if car.v < shift_speeds[1] then 1 elseif car.v < shift_speeds[2] then 2
    elseif car.v < shift_speeds[3] then 3 elseif car.v < shift_speeds[4] then 4 elseif car.v < shift_speeds[5] then 5
    else 6 "Gear chosen from road speed";
  LapSim.Vehicles.PointMassCar car(throttle = 1, brake_force = 0, gear = selected_gear);
  annotation(experiment(StartTime = 0, StopTime = 60, Tolerance = 1e-6, Interval = 0.05),
    Documentation(info="<html><p>Standing start at wide-open throttle; the gear is chosen from road speed by shift_speeds: <pre>m dv/dt = F_e(v, gear(v)) - F_d - F_r</pre></p></html>"));
end WideOpenThrottle;
