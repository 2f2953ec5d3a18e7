within LapSim;
package Interfaces "Power-bond connectors and partial models"
  annotation(Documentation(info="<html><p>Power-bond connectors and partial models.</p></html>"));
end Interfaces;
