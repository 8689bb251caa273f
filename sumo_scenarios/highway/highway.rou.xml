<?xml version="1.0" encoding="UTF-8"?>
<!-- No background traffic; the platoon is inserted by platoon.sumo on route "platoon". -->
<routes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/routes_file.xsd">
    <route id="platoon" edges="h0 h1 h2"/>
</routes>
