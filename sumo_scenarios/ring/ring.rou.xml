<?xml version="1.0" encoding="UTF-8"?>
<!-- No background traffic. The platoon route is the loop repeated: 61 passes of ~2.5 km
     (~150 km, more than a 1-hour run at 30 m/s plus the initial offset). -->
<routes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/routes_file.xsd">
    <route id="loop" edges="r0 r1 r2 r3" repeat="60"/>
</routes>
