within LapSim;
package Vehicles "Assembled vehicles with the lapsim FMU interface"
end Vehicles;
