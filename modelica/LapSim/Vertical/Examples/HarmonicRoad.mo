within LapSim.Vertical.Examples;
model HarmonicRoad "Examples 4.8-4.9: the book's quarter car (rho = 10, w1 = 20 pi, w2 = 2 pi, zeta1 = 0, zeta2 = 0.3) on a harmonic road velocity"
  parameter LapSim.Types.Ratio mass_ratio(min = 0) = 10 "rho = m_s/m_us";
  parameter LapSim.Types.AngularVelocity wheel_hop_frequency(min = 0) = 62.83185307179586 "w1 = sqrt(k_us/m_us) (20 pi rad/s)";
  parameter LapSim.Types.AngularVelocity body_frequency(min = 0) = 6.283185307179586 "w2 = sqrt(k_s/m_s) (2 pi rad/s)";
  parameter LapSim.Types.Ratio tyre_damping_ratio(min = 0) = 0 "zeta1 = c_us/(2 m_us w1) (Ex. 4.9: 0.02)";
  parameter LapSim.Types.Ratio suspension_damping_ratio(min = 0) = 0.3 "zeta2 = c_s/(2 m_s w2)";
  parameter LapSim.Types.Mass sprung_mass(min = 0) = 250 "m_s: scales the forces only, not the normalised responses";
  parameter LapSim.Types.Velocity road_velocity_amplitude = 0.01 "Amplitude of the road velocity dz_0/dt";
  parameter Real road_frequency(unit = "Hz", min = 0) = 1 "Frequency of the road velocity (0: a constant road velocity)";
  output LapSim.Types.Velocity road_velocity "Road velocity dz_0/dt = amplitude cos(2 pi f t)";
  output LapSim.Types.Length tyre_deflection "Tyre deflection x1";
  output LapSim.Types.Length suspension_stroke "Suspension stroke x3";
  output LapSim.Types.Acceleration sprung_acceleration "Sprung-mass acceleration";
  LapSim.Sources.HarmonicOscillator road(amplitude = road_velocity_amplitude, frequency = road_frequency);
  LapSim.Vertical.QuarterCar car(m_s = sprung_mass, m_us = sprung_mass / mass_ratio,
    k_s = sprung_mass * body_frequency ^ 2, c_s = 2 * suspension_damping_ratio * sprung_mass * body_frequency,
    k_us = sprung_mass / mass_ratio * wheel_hop_frequency ^ 2,
    c_us = 2 * tyre_damping_ratio * sprung_mass / mass_ratio * wheel_hop_frequency,
    road_velocity = road.cosine, control_force = 0);
equation
  road_velocity = road.cosine;
  tyre_deflection = car.tyre_deflection;
  suspension_stroke = car.suspension_stroke;
  sprung_acceleration = car.sprung_acceleration;
  annotation(experiment(StartTime = 0, StopTime = 10, Tolerance = 1e-8, Interval = 0.002),
    Documentation(info="<html>
<p>Physical parameters from the normalised ones of Eq. 4.64: m_us = m_s/rho, k_s = m_s w2^2,
c_s = 2 zeta2 m_s w2, k_us = m_us w1^2, c_us = 2 zeta1 m_us w1; the passive suspension (f = 0).
The road velocity is A cos(2 pi f t) from a harmonic oscillator; with f = 0 it is the constant A,
so d(dx/dt)/dA is the book's input vector G, and the states give its A matrix.
Ex. 4.8 finds the suspension mode near w2 (1 Hz) and the wheel hop near w1 (10 Hz);
Ex. 4.9 sweeps w2 over 0.1-2 Hz with zeta1 = 0.02 and minimises
J = 2 pi A u0 (x4'_rms^2 + 5e4 x1_rms^2 + 5e3 x3_rms^2) for A = 1.65e-5, u0 = 80.</p>
</html>"));
end HarmonicRoad;
