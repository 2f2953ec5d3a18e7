within LapSim.Examples;
model CoastDown "Coast-down from 40 m/s in neutral: only drag and rolling resistance decelerate the car"
  LapSim.Vehicles.PointMassCar car(v(start = 40, fixed = true));
equation
  car.throttle = 0;
  car.brake_force = 0;
  car.gear = 0;
  annotation(experiment(StartTime = 0, StopTime = 120, Tolerance = 1e-6, Interval = 0.1));
end CoastDown;
