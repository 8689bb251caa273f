<?xml version="1.0" encoding="UTF-8"?>
<!-- Single-lane ring road, radius 397.89 m (about 2.5 km around), four quarter-circle edges. -->
<nodes>
    <node id="q0" x="397.89" y="0.00" type="priority"/>
    <node id="q1" x="0.00" y="397.89" type="priority"/>
    <node id="q2" x="-397.89" y="0.00" type="priority"/>
    <node id="q3" x="-0.00" y="-397.89" type="priority"/>
</nodes>
