<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-14T22:52:55.276481+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="ring.nod.xml"/>
        <edge-files value="ring.edg.xml"/>
    </input>

    <output>
        <output-file value="ring.net.xml"/>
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

    <location netOffset="397.89,397.89" convBoundary="0.00,0.00,795.78,795.78" origBoundary="-397.89,-397.89,397.89,397.89" projParameter="!"/>

    <edge id=":q0_0" function="internal">
        <lane id=":q0_0_0" index="0" speed="33.33" length="0.14" shape="797.38,397.82 797.38,397.86 797.38,397.89 797.38,397.92 797.38,397.96"/>
    </edge>
    <edge id=":q1_0" function="internal">
        <lane id=":q1_0_0" index="0" speed="33.33" length="0.14" shape="397.96,797.38 397.92,797.38 397.89,797.38 397.86,797.38 397.82,797.38"/>
    </edge>
    <edge id=":q2_0" function="internal">
        <lane id=":q2_0_0" index="0" speed="33.33" length="0.14" shape="-1.60,397.96 -1.60,397.92 -1.60,397.89 -1.60,397.86 -1.60,397.82"/>
    </edge>
    <edge id=":q3_0" function="internal">
        <lane id=":q3_0_0" index="0" speed="33.33" length="0.14" shape="397.82,-1.60 397.86,-1.60 397.89,-1.60 397.92,-1.60 397.96,-1.60"/>
    </edge>

    <edge id="r0" from="q0" to="q1" priority="10" shape="795.78,397.89 794.26,432.57 789.73,466.98 782.22,500.87 771.78,533.98 758.50,566.04 742.47,596.83 723.82,626.11 702.69,653.65 679.24,679.24 653.65,702.69 626.11,723.82 596.83,742.47 566.04,758.50 533.98,771.78 500.87,782.22 466.98,789.73 432.57,794.26 397.89,795.78">
        <lane id="r0_0" index="0" speed="33.33" length="627.18" shape="797.38,397.96 795.86,432.71 791.31,467.26 783.77,501.28 773.28,534.53 759.95,566.72 743.86,597.63 725.13,627.03 703.92,654.68 680.37,680.37 654.68,703.92 627.03,725.13 597.63,743.86 566.72,759.95 534.53,773.28 501.28,783.77 467.26,791.31 432.71,795.86 397.96,797.38"/>
    </edge>
    <edge id="r1" from="q1" to="q2" priority="10" shape="397.89,795.78 363.21,794.26 328.80,789.73 294.91,782.22 261.80,771.78 229.74,758.50 198.95,742.47 169.67,723.82 142.13,702.69 116.54,679.24 93.09,653.65 71.96,626.11 53.31,596.83 37.28,566.04 24.00,533.98 13.56,500.87 6.05,466.98 1.52,432.57 0.00,397.89">
        <lane id="r1_0" index="0" speed="33.33" length="627.18" shape="397.82,797.38 363.07,795.86 328.52,791.31 294.50,783.77 261.25,773.28 229.06,759.95 198.15,743.86 168.75,725.13 141.10,703.92 115.41,680.37 91.86,654.68 70.65,627.03 51.92,597.63 35.83,566.72 22.50,534.53 12.01,501.28 4.47,467.26 -0.08,432.71 -1.60,397.96"/>
    </edge>
    <edge id="r2" from="q2" to="q3" priority="10" shape="0.00,397.89 1.52,363.21 6.05,328.80 13.56,294.91 24.00,261.80 37.28,229.74 53.31,198.95 71.96,169.67 93.09,142.13 116.54,116.54 142.13,93.09 169.67,71.96 198.95,53.31 229.74,37.28 261.80,24.00 294.91,13.56 328.80,6.05 363.21,1.52 397.89,0.00">
        <lane id="r2_0" index="0" speed="33.33" length="627.18" shape="-1.60,397.82 -0.08,363.07 4.47,328.52 12.01,294.50 22.50,261.25 35.83,229.06 51.92,198.15 70.65,168.75 91.86,141.10 115.41,115.41 141.10,91.86 168.75,70.65 198.15,51.92 229.06,35.83 261.25,22.50 294.50,12.01 328.52,4.47 363.07,-0.08 397.82,-1.60"/>
    </edge>
    <edge id="r3" from="q3" to="q0" priority="10" shape="397.89,0.00 432.57,1.52 466.98,6.05 500.87,13.56 533.98,24.00 566.04,37.28 596.83,53.31 626.11,71.96 653.65,93.09 679.24,116.54 702.69,142.13 723.82,169.67 742.47,198.95 758.50,229.74 771.78,261.80 782.22,294.91 789.73,328.80 794.26,363.21 795.78,397.89">
        <lane id="r3_0" index="0" speed="33.33" length="627.18" shape="397.96,-1.60 432.71,-0.08 467.26,4.47 501.28,12.01 534.53,22.50 566.72,35.83 597.63,51.92 627.03,70.65 654.68,91.86 680.37,115.41 703.92,141.10 725.13,168.75 743.86,198.15 759.95,229.06 773.28,261.25 783.77,294.50 791.31,328.52 795.86,363.07 797.38,397.82"/>
    </edge>

    <junction id="q0" type="priority" x="795.78" y="397.89" incLanes="r3_0" intLanes=":q0_0_0" shape="798.98,397.75 795.78,397.89 798.98,398.03 798.98,397.89">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>
    <junction id="q1" type="priority" x="397.89" y="795.78" incLanes="r0_0" intLanes=":q1_0_0" shape="398.03,798.98 397.89,795.78 397.75,798.98 397.89,798.98">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>
    <junction id="q2" type="priority" x="0.00" y="397.89" incLanes="r1_0" intLanes=":q2_0_0" shape="-3.20,398.03 0.00,397.89 -3.20,397.75 -3.20,397.89">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>
    <junction id="q3" type="priority" x="397.89" y="0.00" incLanes="r2_0" intLanes=":q3_0_0" shape="397.89,0.00 398.03,-3.20 397.89,-3.20 397.81,-3.20">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>

    <connection from="r0" to="r1" fromLane="0" toLane="0" via=":q1_0_0" dir="s" state="M"/>
    <connection from="r1" to="r2" fromLane="0" toLane="0" via=":q2_0_0" dir="s" state="M"/>
    <connection from="r2" to="r3" fromLane="0" toLane="0" via=":q3_0_0" dir="s" state="M"/>
    <connection from="r3" to="r0" fromLane="0" toLane="0" via=":q0_0_0" dir="s" state="M"/>

    <connection from=":q0_0" to="r0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":q1_0" to="r1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":q2_0" to="r2" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":q3_0" to="r3" fromLane="0" toLane="0" dir="s" state="M"/>

</net>
