within LapSim;
package Types "Physical quantities with SI units"
  type Mass = Real(final quantity="Mass", final unit="kg", min=0);
  type Length = Real(final quantity="Length", final unit="m");
  type Area = Real(final quantity="Area", final unit="m2", min=0);
  type Velocity = Real(final quantity="Velocity", final unit="m/s");
  type Acceleration = Real(final quantity="Acceleration", final unit="m/s2");
  type Force = Real(final quantity="Force", final unit="N");
  type Torque = Real(final quantity="Torque", final unit="N.m");
  type AngularVelocity = Real(final quantity="AngularVelocity", final unit="rad/s");
  type Density = Real(final quantity="Density", final unit="kg/m3", min=0);
  type Ratio = Real(final quantity="Ratio", final unit="1");
  type Efficiency = Real(final quantity="Efficiency", final unit="1", min=0, max=1);
  type RollingCoefficientQuadratic = Real(final quantity="RollingCoefficientQuadratic", final unit="s2/m2");
  type GearIndex = Real(final quantity="GearIndex", final unit="1");
  annotation(Documentation(info="<html><p>Physical quantities with SI units; every variable of the library has one of these units.</p></html>"));
end Types;
