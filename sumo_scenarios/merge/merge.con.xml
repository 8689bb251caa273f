<?xml version="1.0" encoding="UTF-8"?>
<!-- The ramp becomes the acceleration lane m1_0, which ends at c: ramp traffic must change
     lanes left within 300 m. The motorway lanes keep their order (index +1 on m1). -->
<connections>
    <connection from="m0" to="m1" fromLane="0" toLane="1"/>
    <connection from="m0" to="m1" fromLane="1" toLane="2"/>
    <connection from="m0" to="m1" fromLane="2" toLane="3"/>
    <connection from="ramp" to="m1" fromLane="0" toLane="0"/>
    <connection from="m1" to="m2" fromLane="1" toLane="0"/>
    <connection from="m1" to="m2" fromLane="2" toLane="1"/>
    <connection from="m1" to="m2" fromLane="3" toLane="2"/>
</connections>
