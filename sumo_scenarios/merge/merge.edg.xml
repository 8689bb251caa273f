<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="m0" from="a" to="b" priority="10" numLanes="3" speed="33.33"/>
    <edge id="m1" from="b" to="c" priority="10" numLanes="4" speed="33.33"/>
    <edge id="m2" from="c" to="d" priority="10" numLanes="3" speed="33.33"/>
    <edge id="ramp" from="ramp_start" to="b" priority="5" numLanes="1" speed="22.22"/>
</edges>
