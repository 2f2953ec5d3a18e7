within LapSim;
package Interfaces "Power-bond connectors and partial models"
end Interfaces;
