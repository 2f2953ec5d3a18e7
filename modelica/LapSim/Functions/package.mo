within LapSim;
package Functions "Helper functions"
  annotation(Documentation(info="<html><p>Helper functions.</p></html>"));
end Functions;
