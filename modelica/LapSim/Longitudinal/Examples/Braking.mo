within LapSim.Longitudinal.Examples;
model Braking "Example 4.3: a 2000 kg car braking from 12 m/s with a constant 2000 N (Problem 2: 1000 N)"
  // The book's symbols; they differ from the vehicle's parameter names (pymoca binds x = x to itself).
  parameter LapSim.Types.Mass m(min = 0) = 2000 "Vehicle mass";
  parameter LapSim.Types.Acceleration g(min = 0) = 9.8 "Gravitational acceleration (the book's 9.8)";
  parameter LapSim.Types.Ratio f(min = 0) = 0.02 "Rolling-resistance coefficient";
  parameter LapSim.Types.Density rho(min = 0) = 1.202 "Air density";
  parameter LapSim.Types.Ratio C_d(min = 0) = 0.4 "Drag coefficient";
  parameter LapSim.Types.Area A(min = 0) = 2 "Frontal area";
  parameter LapSim.Types.Velocity u_w = 0 "Head wind";
  parameter LapSim.Types.Force F_b(min = 0) = 2000 "Constant brake force (Problem 2: 1000 N)";
  parameter Real Theta(unit = "rad") = 0 "Road grade";
  parameter LapSim.Types.Length a(min = 0) = 1.0 "Centre of gravity to the front axle (Problem 1's car; Ex. 4.3 gives none)";
  parameter LapSim.Types.Length b(min = 0) = 1.5 "Centre of gravity to the rear axle (Problem 1's car)";
  parameter LapSim.Types.Length h(min = 0) = 0.6 "Height of the centre of gravity (Problem 1's car)";
  // The starts are given on the outputs too: the FMU build names each state after its output alias
  // and takes the alias's start value.
  output LapSim.Types.Velocity speed(start = 12, fixed = true) "Forward speed u, 12 m/s when the brakes are applied";
  output LapSim.Types.Length distance(start = 0, fixed = true) "Distance travelled since the brakes were applied";
  output LapSim.Types.Acceleration acceleration "Forward acceleration du/dt";
  output LapSim.Types.Force front_axle_load "Front axle load during the stop (Eq. 4.7)";
  output LapSim.Types.Force rear_axle_load "Rear axle load during the stop (Eq. 4.8)";
  LapSim.Longitudinal.LongitudinalVehicle car(mass = m, gravity = g, rolling_coefficient = f, air_density = rho,
    drag_coefficient = C_d, frontal_area = A, wind_speed = u_w, cg_to_front_axle = a, cg_to_rear_axle = b,
    cg_height = h, tractive_force = 0, braking_force = F_b, road_grade = Theta,
    body(v(start = 12, fixed = true), s(start = 0, fixed = true)));
equation
  speed = car.body.v;
  distance = car.body.s;
  acceleration = car.body.a;
  front_axle_load = car.loads.front_axle_load;
  rear_axle_load = car.loads.rear_axle_load;
  annotation(experiment(StartTime = 0, StopTime = 12, Tolerance = 1e-8, Interval = 0.01),
    Documentation(info="<html>
<p>Eq. 4.12 with F_x = -F_b, u(0) = 12 m/s, m = 2000 kg, f = 0.02, &rho; = 1.202 kg/m3, C_d = 0.4,
A = 2 m2, u_w = 0, &Theta; = 0. Eq. 4.16 with the drag at the mean speed, t_stop = m u_i / F_x with
F_x = 2000 + 0.02 * 2000 * 9.8 + 0.5 * 1.202 * 0.4 * 2 * 6^2 N, predicts 9.89 s; the book's
simulation (Fig. 4.7) agrees. Problem 2 asks for the same with F_b = 1000 N.</p>
</html>"));
end Braking;
