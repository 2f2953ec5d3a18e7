within LapSim.Longitudinal;
model LongitudinalVehicle "Textbook longitudinal vehicle m du/dt = F_x - W sin(Theta) - f W cos(Theta) - D_A (Eq. 4.12), with its axle loads"
  // Names differ from the components' on purpose: pymoca 0.12 binds a modifier x = x to itself.
  parameter LapSim.Types.Mass mass(min = 0) "Vehicle mass m";
  parameter LapSim.Types.Acceleration gravity(min = 0) = 9.81 "Gravitational acceleration g";
  parameter LapSim.Types.Ratio rolling_coefficient(min = 0) "Rolling-resistance coefficient f (Eq. 4.6)";
  parameter LapSim.Types.Density air_density(min = 0) = 1.202 "Air density rho";
  parameter LapSim.Types.Ratio drag_coefficient(min = 0) "Drag coefficient C_d";
  parameter LapSim.Types.Area frontal_area(min = 0) "Frontal area A";
  parameter LapSim.Types.Velocity wind_speed = 0 "Wind speed u_w, positive for a head wind (Eq. 4.5)";
  parameter LapSim.Types.Length cg_to_front_axle(min = 0) "a: centre of gravity to the front axle";
  parameter LapSim.Types.Length cg_to_rear_axle(min = 0) "b: centre of gravity to the rear axle";
  parameter LapSim.Types.Length cg_height(min = 0) "h: height of the centre of gravity";
  parameter LapSim.Types.Length drag_height(min = 0) = 0 "h_A: height at which the drag acts";
  input LapSim.Types.Force tractive_force "Tyre tractive force F_xf + F_xr (positive forward)";
  input LapSim.Types.Force braking_force "Brake force at the tyres, >= 0, faded out at standstill";
  input Real road_grade(unit = "rad") "Road grade angle Theta, positive uphill";
  LapSim.Components.PointMass body(m = mass);
  LapSim.Longitudinal.TractiveForce traction(force = tractive_force);
  LapSim.Components.Brake brake(commanded_force = braking_force);
  LapSim.Components.AerodynamicLoad drag(rho = air_density, cd = drag_coefficient, area = frontal_area,
    wind = wind_speed, travel_heading = 0);
  LapSim.Components.LoadedRollingResistance rolling(m = mass, g = gravity, u0 = rolling_coefficient, u1 = 0,
    downforce = 0, grade = road_grade);
  LapSim.Components.GradeResistance slope(m = mass, g = gravity, grade = road_grade);
  LapSim.Longitudinal.AxleLoads loads(m = mass, g = gravity, a = cg_to_front_axle, b = cg_to_rear_axle,
    h = cg_height, h_aero = drag_height, acceleration = body.a, drag_force = drag.f_resist, grade = road_grade);
equation
  connect(traction.port, body.port);
  connect(brake.port, body.port);
  connect(drag.port, body.port);
  connect(rolling.port, body.port);
  connect(slope.port, body.port);
  annotation(Documentation(info="<html>
<p>Eq. 4.4 with R_hx = 0, the drag of Eq. 4.5 and the rolling resistance of Eq. 4.6:</p>
<pre>  m du/dt = F_x - F_b - W sin(Theta) - f W cos(Theta) - 0.5 rho C_d A (u + u_w)^2   (4.12)</pre>
<p>The brake and the rolling resistance fade out linearly below 0.01 m/s, which stops the car
and keeps it stopped (the book's MATLAB model sets du/dt = 0 for u &lt;= 0). The axle loads of
Eqs. 4.7-4.8 are computed from the same acceleration and drag.</p>
</html>"));
end LongitudinalVehicle;
