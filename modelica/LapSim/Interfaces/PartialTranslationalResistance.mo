within LapSim.Interfaces;
partial model PartialTranslationalResistance "Force element to the ground that opposes the motion of its port"
  LapSim.Interfaces.TranslationalPort port "Attached to the chassis";
  LapSim.Types.Force f_resist "Resisting force, positive when it opposes forward motion";
equation
  port.f = f_resist;
  annotation(Documentation(info="<html><p>Force element to the ground: <pre>port.f = f_resist</pre> positive f_resist opposes forward motion.</p></html>"));
end PartialTranslationalResistance;
