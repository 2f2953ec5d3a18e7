within LapSim.Lateral.Examples;
model SineSteer "Example 4.6: the two-DOF and three-DOF models under a 0.5 deg, 1/3 Hz sine steer at the characteristic speed"
  parameter Real steering_amplitude(unit = "rad") = 0.008726646259971648 "Sine steer amplitude (0.5 deg)";
  parameter Real steering_frequency(unit = "Hz", min = 0) = 0.3333333333333333 "Sine steer frequency";
  parameter LapSim.Types.Velocity speed(min = 0) = 33.7256 "Forward speed u0, the characteristic speed sqrt(L/K_us)";
  output Real steering(unit = "rad") "Front steer angle delta";
  output LapSim.Types.Velocity lateral_velocity_2dof "Two-DOF lateral velocity v";
  output LapSim.Types.AngularVelocity yaw_rate_2dof "Two-DOF yaw rate r";
  output LapSim.Types.Acceleration lateral_acceleration_2dof "Two-DOF lateral acceleration";
  output LapSim.Types.Velocity lateral_velocity_3dof "Three-DOF lateral velocity u0 beta";
  output LapSim.Types.AngularVelocity yaw_rate_3dof "Three-DOF yaw rate r";
  output LapSim.Types.Acceleration lateral_acceleration_3dof "Three-DOF lateral acceleration";
  output Real roll_angle(unit = "rad") "Three-DOF roll angle phi";
  LapSim.Sources.HarmonicOscillator steer(amplitude = steering_amplitude, frequency = steering_frequency);
  LapSim.Lateral.BicycleModel two_dof(m = 1500, Iz = 2420, a = 1.14, b = 1.4, C_f = 88000, C_r = 94000,
    u0 = speed, steering = steer.sine);
  LapSim.Lateral.RollModel three_dof(m_R = 1363.64, m_NR = 136.36, Ixx_R = 400, Ixz_R = 75, Izz_R = 2200,
    Izz_NR = 220, a = 1.14, b = 1.4, c = 0.14, e = 1.4, h = 0.35, theta_R = 0.08726646259971647,
    C_f = 88000, C_r = 94000, C_gamma_f = 4000, camber_per_roll = 0.8, roll_steer_rear = -0.095,
    k_R = 40107.04565915763, c_R = 1203.2113697747288, u0 = speed, g = 9.81, steering = steer.sine);
equation
  steering = steer.sine;
  lateral_velocity_2dof = two_dof.v;
  yaw_rate_2dof = two_dof.r;
  lateral_acceleration_2dof = two_dof.a_y;
  lateral_velocity_3dof = three_dof.v;
  yaw_rate_3dof = three_dof.r;
  lateral_acceleration_3dof = three_dof.a_y;
  roll_angle = three_dof.phi;
  annotation(experiment(StartTime = 0, StopTime = 6, Tolerance = 1e-8, Interval = 0.01),
    Documentation(info="<html>
<p>delta = 0.5 deg sin(2 pi t/3). Two-DOF (Ex4_6a.m): m = 1500 kg, I_z = 2420 kg m2, a = 1.14 m,
L = 2.54 m, C_f = 2 x 44000 N/rad, C_r = 2 x 47000 N/rad. Three-DOF (Ex4_6b.m): m_R = 1363.64 kg,
m_NR = 136.36 kg, I_zz,NR = 220, I_xx,R = 400, I_xz,R = 75, I_zz,R = 2200 kg m2, c = 0.14 m,
e = 1.4 m, h = 0.35 m, theta_R = 5 deg, C_gamma,f = 2 x 2000 N/rad, d gamma_f/d phi = 0.8,
d delta_r/d phi = -0.095, k_R = 700 N m/deg, c_R = 21 N m s/deg, u0 = 33.7256 m/s
(Figs. 4.13-4.14).</p>
</html>"));
end SineSteer;
