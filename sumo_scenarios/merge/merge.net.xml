<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-14T22:53:06.864657+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="merge.nod.xml"/>
        <edge-files value="merge.edg.xml"/>
        <connection-files value="merge.con.xml"/>
    </input>

    <output>
        <output-file value="merge.net.xml"/>
    </output>

    <junctions>
        <no-turnarounds value="true"/>
    </junctions>

    <report>
        <no-warnings value="false"/>
    </report>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,120.00" convBoundary="0.00,0.00,8000.00,120.00" origBoundary="0.00,-120.00,8000.00,0.00" projParameter="!"/>

    <edge id=":b_0" function="internal">
        <lane id=":b_0_0" index="0" speed="27.77" length="3.31" shape="2950.53,108.47 2951.50,108.66 2952.16,108.76 2952.83,108.79 2953.82,108.80"/>
    </edge>
    <edge id=":b_1" function="internal">
        <lane id=":b_1_0" index="0" speed="33.33" length="3.32" shape="2950.50,112.00 2953.82,112.00"/>
        <lane id=":b_1_1" index="1" speed="33.33" length="3.32" shape="2950.50,115.20 2953.82,115.20"/>
        <lane id=":b_1_2" index="2" speed="33.33" length="3.32" shape="2950.50,118.40 2953.82,118.40"/>
    </edge>
    <edge id=":c_0" function="internal">
        <lane id=":c_0_0" index="0" speed="33.33" length="8.00" shape="3296.00,112.00 3304.00,112.00"/>
        <lane id=":c_0_1" index="1" speed="33.33" length="8.00" shape="3296.00,115.20 3304.00,115.20"/>
        <lane id=":c_0_2" index="2" speed="33.33" length="8.00" shape="3296.00,118.40 3304.00,118.40"/>
    </edge>

    <edge id="m0" from="a" to="b" priority="10">
        <lane id="m0_0" index="0" speed="33.33" length="2950.50" shape="0.00,112.00 2950.50,112.00"/>
        <lane id="m0_1" index="1" speed="33.33" length="2950.50" shape="0.00,115.20 2950.50,115.20"/>
        <lane id="m0_2" index="2" speed="33.33" length="2950.50" shape="0.00,118.40 2950.50,118.40"/>
    </edge>
    <edge id="m1" from="b" to="c" priority="10">
        <lane id="m1_0" index="0" speed="33.33" length="342.18" acceleration="1" shape="2953.82,108.80 3296.00,108.80"/>
        <lane id="m1_1" index="1" speed="33.33" length="342.18" shape="2953.82,112.00 3296.00,112.00"/>
        <lane id="m1_2" index="2" speed="33.33" length="342.18" shape="2953.82,115.20 3296.00,115.20"/>
        <lane id="m1_3" index="3" speed="33.33" length="342.18" shape="2953.82,118.40 3296.00,118.40"/>
    </edge>
    <edge id="m2" from="c" to="d" priority="10">
        <lane id="m2_0" index="0" speed="33.33" length="4696.00" shape="3304.00,112.00 8000.00,112.00"/>
        <lane id="m2_1" index="1" speed="33.33" length="4696.00" shape="3304.00,115.20 8000.00,115.20"/>
        <lane id="m2_2" index="2" speed="33.33" length="4696.00" shape="3304.00,118.40 8000.00,118.40"/>
    </edge>
    <edge id="ramp" from="ramp_start" to="b" priority="5">
        <lane id="ramp_0" index="0" speed="22.22" length="561.11" shape="2400.31,-1.57 2950.53,108.47"/>
    </edge>

    <junction id="a" type="dead_end" x="0.00" y="120.00" incLanes="" intLanes="" shape="0.00,120.00 0.00,110.40"/>
    <junction id="b" type="priority" x="3000.00" y="120.00" incLanes="ramp_0 m0_0 m0_1 m0_2" intLanes=":b_0_0 :b_1_0 :b_1_1 :b_1_2" shape="2953.82,120.00 2953.82,107.20 2952.71,107.19 2952.32,107.16 2951.94,107.11 2951.47,107.03 2950.85,106.91 2950.22,110.04 2950.50,110.40 2950.50,120.00">
        <request index="0" response="0000" foes="0000" cont="0"/>
        <request index="1" response="0000" foes="0000" cont="0"/>
        <request index="2" response="0000" foes="0000" cont="0"/>
        <request index="3" response="0000" foes="0000" cont="0"/>
    </junction>
    <junction id="c" type="priority" x="3300.00" y="120.00" incLanes="m1_0 m1_1 m1_2 m1_3" intLanes=":c_0_0 :c_0_1 :c_0_2" shape="3304.00,120.00 3304.00,110.40 3300.97,109.57 3299.03,108.03 3297.79,107.44 3296.00,107.20 3296.00,120.00">
        <request index="0" response="000" foes="000" cont="0"/>
        <request index="1" response="000" foes="000" cont="0"/>
        <request index="2" response="000" foes="000" cont="0"/>
    </junction>
    <junction id="d" type="dead_end" x="8000.00" y="120.00" incLanes="m2_0 m2_1 m2_2" intLanes="" shape="8000.00,110.40 8000.00,120.00"/>
    <junction id="ramp_start" type="dead_end" x="2400.00" y="0.00" incLanes="" intLanes="" shape="2400.00,0.00 2400.63,-3.14"/>

    <connection from="m0" to="m1" fromLane="0" toLane="1" via=":b_1_0" dir="s" state="M"/>
    <connection from="m0" to="m1" fromLane="1" toLane="2" via=":b_1_1" dir="s" state="M"/>
    <connection from="m0" to="m1" fromLane="2" toLane="3" via=":b_1_2" dir="s" state="M"/>
    <connection from="m1" to="m2" fromLane="1" toLane="0" via=":c_0_0" dir="s" state="M"/>
    <connection from="m1" to="m2" fromLane="2" toLane="1" via=":c_0_1" dir="s" state="M"/>
    <connection from="m1" to="m2" fromLane="3" toLane="2" via=":c_0_2" dir="s" state="M"/>
    <connection from="ramp" to="m1" fromLane="0" toLane="0" via=":b_0_0" dir="s" state="M"/>

    <connection from=":b_0" to="m1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":b_1" to="m1" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":b_1" to="m1" fromLane="1" toLane="2" dir="s" state="M"/>
    <connection from=":b_1" to="m1" fromLane="2" toLane="3" dir="s" state="M"/>
    <connection from=":c_0" to="m2" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":c_0" to="m2" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":c_0" to="m2" fromLane="2" toLane="2" dir="s" state="M"/>

</net>
