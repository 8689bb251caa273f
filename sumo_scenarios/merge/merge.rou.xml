<?xml version="1.0" encoding="UTF-8"?>
<!-- Human-driven background traffic: default Krauss car following (sigma 0.5) with a spread of
     desired speeds and LC2013 lane changing (cars assertive: lcAssertive 3, so they merge into
     gaps of 30 m); flows run from t=0; the platoon is inserted after
     the scenario's warm-up so that traffic is already ahead of it. -->
<routes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/routes_file.xsd">
    <vType id="human" vClass="passenger" length="4.5" minGap="2.5" accel="2.6" decel="4.5" sigma="0.5" speedFactor="normc(1.0,0.1,0.7,1.3)" lcAssertive="3" lcSpeedGain="2" lcCooperative="0.5"/>
    <vType id="truck" vClass="truck" length="12.0" minGap="2.5" accel="1.3" decel="4.0" sigma="0.5" maxSpeed="25.0" speedFactor="normc(1.0,0.05,0.8,1.2)"/>
    <route id="platoon" edges="m0 m1 m2"/>
    <route id="main" edges="m0 m1 m2"/>
    <route id="onramp" edges="ramp m1 m2"/>
    <flow id="main_cars" type="human" route="main" begin="0" end="100000" vehsPerHour="2700" departLane="random" departPos="base" departSpeed="desired"/>
    <flow id="main_trucks" type="truck" route="main" begin="0" end="100000" vehsPerHour="300" departLane="0" departPos="base" departSpeed="desired"/>
    <flow id="ramp_cars" type="human" route="onramp" begin="0" end="100000" vehsPerHour="700" departLane="0" departPos="base" departSpeed="desired"/>
</routes>
