within LapSim;
package Examples "Runnable experiments"
  annotation(Documentation(info="<html><p>Runnable experiments with their inputs bound in the model.</p></html>"));
end Examples;
