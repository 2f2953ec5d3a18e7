within LapSim.Examples;
model WideOpenThrottle "Standing start at wide-open throttle, shifting up by road speed"
  parameter Real shift_speeds[5](each unit = "m/s") = {15.5, 22.1, 28.7, 35.8, 43.0} "Road speeds of the upshifts 1-2 .. 5-6";
  LapSim.Vehicles.PointMassCar car;
equation
  car.throttle = 1;
  car.brake_force = 0;
  car.gear = if car.v < shift_speeds[1] then 1 elseif car.v < shift_speeds[2] then 2 elseif car.v < shift_speeds[3] then 3
    elseif car.v < shift_speeds[4] then 4 elseif car.v < shift_speeds[5] then 5 else 6;
  annotation(experiment(StartTime = 0, StopTime = 60, Tolerance = 1e-6, Interval = 0.05));
end WideOpenThrottle;
