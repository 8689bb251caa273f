<?xml version="1.0" encoding="UTF-8"?>
<!-- Three-lane motorway (8 km) with a single-lane on-ramp joining at 3 km through a 300 m
     acceleration lane. -->
<nodes>
    <node id="a" x="0.0" y="0.0" type="priority"/>
    <node id="b" x="3000.0" y="0.0" type="priority"/>
    <node id="c" x="3300.0" y="0.0" type="priority"/>
    <node id="d" x="8000.0" y="0.0" type="priority"/>
    <node id="ramp_start" x="2400.0" y="-120.0" type="priority"/>
</nodes>
