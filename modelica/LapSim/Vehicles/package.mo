within LapSim;
package Vehicles "Assembled vehicles with the lapsim FMU interface"
  annotation(Documentation(info="<html><p>Assembled vehicles with the lapsim FMU interface.</p></html>"));
end Vehicles;
