within LapSim;
package Components "Physical components of the point-mass car"
end Components;
