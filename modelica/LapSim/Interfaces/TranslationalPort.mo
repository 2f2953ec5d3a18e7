within LapSim.Interfaces;
connector TranslationalPort "Translational power bond: effort force, flow velocity (power = f*v)"
  LapSim.Types.Velocity v "Velocity of the contact point";
  flow LapSim.Types.Force f "Force acting on the component";
end TranslationalPort;
