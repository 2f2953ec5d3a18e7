within LapSim.Interfaces;
connector TranslationalPort "Translational power bond: effort force, flow velocity (power = f*v)"
  LapSim.Types.Velocity v "Velocity of the contact point";
  flow LapSim.Types.Force f "Force acting on the component";
  annotation(Documentation(info="<html><p>Translational power bond, effort force and flow velocity: <pre>P = f v</pre> Velocity-based, so connected systems stay index 1.</p></html>"));
end TranslationalPort;
