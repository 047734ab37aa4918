<?xml version="1.0" encoding="UTF-8"?>
<!-- Vehicle types and routes of one intersection. Vehicles are added by IntersectionEnv at each reset.
     sigma=0 and speedDev=0 make every car drive exactly at its desired speed (timings are set by the env's seed).
     The crossing cars ignore vehicles already in the junction (jmIgnoreJunctionFoeProb=1): they never yield;
     tau=0.5 lets them follow each other 0.9 s apart at full speed. -->
<routes>
    <vType id="ego" vClass="passenger" accel="3.0" decel="6.0" emergencyDecel="9.0" sigma="0" speedFactor="1" speedDev="0"
           length="5" width="1.8" minGap="2.5" maxSpeed="13.89" color="1,0.8,0"/>
    <vType id="car" vClass="passenger" accel="2.6" decel="4.5" emergencyDecel="9.0" sigma="0" speedFactor="1" speedDev="0"
           length="5" width="1.8" minGap="2.5" tau="0.5" maxSpeed="13.89" color="0.2,0.4,1"
           jmIgnoreJunctionFoeProb="1" jmIgnoreFoeProb="1" jmIgnoreFoeSpeed="100"/>
    <route id="ego" edges="WC CE"/>
    <route id="south" edges="NC CS"/>
    <route id="north" edges="SC CN"/>
</routes>
