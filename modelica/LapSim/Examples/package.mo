within LapSim;
package Examples "Runnable experiments"
end Examples;
