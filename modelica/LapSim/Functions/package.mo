within LapSim;
package Functions "Helper functions"
end Functions;
