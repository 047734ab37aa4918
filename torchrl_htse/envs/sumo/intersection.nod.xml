<?xml version="1.0" encoding="UTF-8"?>
<!-- One four-arm junction. The ego drives W -> E on the minor road (x axis); crossing traffic drives
     N <-> S on the major road (y axis), which has priority. Coordinates in metres, junction centre at 0. -->
<nodes>
    <node id="C" x="0" y="0" type="priority"/>
    <node id="W" x="-100" y="0" type="dead_end"/>
    <node id="E" x="100" y="0" type="dead_end"/>
    <node id="N" x="0" y="200" type="dead_end"/>
    <node id="S" x="0" y="-200" type="dead_end"/>
</nodes>
