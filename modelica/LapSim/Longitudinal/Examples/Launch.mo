within LapSim.Longitudinal.Examples;
model Launch "Problem 1 of Chapter 4: a FWD car starting with 600 N.m on the front axle, optionally up a slope and on a slippery road"
  // The book's symbols; they differ from the vehicle's parameter names (pymoca binds x = x to itself).
  parameter LapSim.Types.Mass m(min = 0) = 1000 "Vehicle mass";
  parameter LapSim.Types.Acceleration g(min = 0) = 10 "Gravitational acceleration (the problem's 10 m/s2)";
  parameter LapSim.Types.Ratio f(min = 0) = 0.02 "Rolling-resistance coefficient";
  parameter LapSim.Types.Length a(min = 0) = 1.0 "Centre of gravity to the front axle";
  parameter LapSim.Types.Length b(min = 0) = 1.5 "Centre of gravity to the rear axle";
  parameter LapSim.Types.Length h(min = 0) = 0.6 "Height of the centre of gravity";
  parameter LapSim.Types.Length r_w(min = 0) = 0.3 "Front tyre radius";
  parameter LapSim.Types.Torque T_drive = 600 "Driving torque on the front axle";
  parameter Real Theta(unit = "rad") = 0 "Road grade (part b: asin(0.05), a 5 % slope)";
  parameter LapSim.Types.Ratio mu(min = 0) = 1.0 "Tyre-road friction (dry: the limit is not reached)";
  parameter Real driven_axle_sign(unit = "1", min = -1, max = 1) = 1 "+1: front-wheel drive (the problem's), -1: rear-wheel drive (Problem 6)";
  parameter LapSim.Types.Ratio C_d(min = 0) = 0.4 "Drag coefficient (not in the problem; nil at start-up)";
  parameter LapSim.Types.Area A(min = 0) = 2 "Frontal area (not in the problem)";
  output LapSim.Types.Velocity speed(start = 0, fixed = true) "Forward speed u, from rest";
  output LapSim.Types.Acceleration acceleration "Forward acceleration du/dt";
  output LapSim.Types.Force tractive_force "Tractive force the driven tyres deliver";
  output LapSim.Types.Force max_tractive_force "Friction limit of the driven axle with its load transfer";
  output LapSim.Types.Force front_axle_load "Front axle load (Eq. 4.7)";
  output LapSim.Types.Force rear_axle_load "Rear axle load (Eq. 4.8)";
  LapSim.Longitudinal.LongitudinalVehicle car(mass = m, gravity = g, rolling_coefficient = f, drag_coefficient = C_d,
    frontal_area = A, cg_to_front_axle = a, cg_to_rear_axle = b, cg_height = h,
    tractive_force = grip.force, braking_force = 0, road_grade = Theta, body(v(start = 0, fixed = true)));
  // Not named "traction": a modifier of car looks names up inside car first, and car has a "traction".
  LapSim.Longitudinal.TractionLimit grip(friction_coefficient = mu, drive_sign = driven_axle_sign, mass = m, gravity = g,
    cg_to_front_axle = a, cg_to_rear_axle = b, cg_height = h,
    demanded_force = T_drive / r_w, drag_force = car.drag.f_resist, rolling_force = car.rolling.f_resist,
    grade = Theta);
equation
  speed = car.body.v;
  acceleration = car.body.a;
  tractive_force = grip.force;
  max_tractive_force = grip.max_force;
  front_axle_load = car.loads.front_axle_load;
  rear_axle_load = car.loads.rear_axle_load;
  annotation(experiment(StartTime = 0, StopTime = 5, Tolerance = 1e-8, Interval = 0.01),
    Documentation(info="<html>
<p>Problem 1 of Chapter 4: m = 1000 kg, h = 0.6 m, a = 1.0 m, b = 1.5 m, f = 0.02, g = 10 m/s2,
FWD, front tyre radius 0.3 m, 600 N.m on the front axle. (a) The start-up acceleration on the
flat, (T/r_w - f m g)/m = 1.8 m/s2. (b) The axle loads at start-up on a 5 % slope (the problem
takes sin(Theta) = 0.05, cos(Theta) = 1). With a low mu the front axle's friction limit, with
its own load transfer (<code>TractionLimit</code>), caps the thrust.</p>
</html>"));
end Launch;
