within LapSim.Examples;
model CoastDown "Coast-down from 40 m/s in neutral: only drag and rolling resistance decelerate the car"
  LapSim.Vehicles.PointMassCar car(v(start = 40, fixed = true), throttle = 0, brake_force = 0, gear = 0);
  annotation(experiment(StartTime = 0, StopTime = 120, Tolerance = 1e-6, Interval = 0.1),
    Documentation(info="<html><p>Coast-down in neutral; with the fade-out inactive the speed follows <pre>m dv/dt = -(1/2 rho C_d A + u1 m g) v^2 - u0 m g</pre> which has a closed-form solution (tested in test_fmu_physics).</p></html>"));
end CoastDown;
