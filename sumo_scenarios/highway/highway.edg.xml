<?xml version="1.0" encoding="UTF-8"?>
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="h0" from="n0" to="n1" priority="10" numLanes="3" speed="33.33"/>
    <edge id="h1" from="n1" to="n2" priority="10" numLanes="3" speed="33.33"/>
    <edge id="h2" from="n2" to="n3" priority="10" numLanes="3" speed="33.33"/>
</edges>
