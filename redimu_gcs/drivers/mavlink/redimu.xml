<?xml version="1.0"?>
<!--
  The redimu-gcs MAVLink dialect: common.xml plus the one message MAVLink lacks, a PPS edge,
  and two of ArduPilot's (ardupilotmega.xml, same ids and fields, so the same CRC): the
  autopilot's second AHRS and its EKF status, shown beside ATTITUDE as references.
  drivers/mavlink_env.py generates the Python module from this file with pymavlink's mavgen.
  Message ids 42900-42909 are kept for this project.
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
    <message id="178" name="AHRS2">
      <description>ArduPilot's secondary attitude estimate (as in ardupilotmega.xml).</description>
      <field type="float" name="roll" units="rad">Roll.</field>
      <field type="float" name="pitch" units="rad">Pitch.</field>
      <field type="float" name="yaw" units="rad">Yaw.</field>
      <field type="float" name="altitude" units="m">Altitude above mean sea level.</field>
      <field type="int32_t" name="lat" units="degE7">Latitude.</field>
      <field type="int32_t" name="lng" units="degE7">Longitude.</field>
    </message>
    <message id="193" name="EKF_STATUS_REPORT">
      <description>ArduPilot's EKF status (as in ardupilotmega.xml): flags and variances.</description>
      <field type="uint16_t" name="flags">EKF_STATUS_FLAGS of ardupilotmega.xml: which estimates are good.</field>
      <field type="float" name="velocity_variance">Velocity innovation test ratio.</field>
      <field type="float" name="pos_horiz_variance">Horizontal position innovation test ratio.</field>
      <field type="float" name="pos_vert_variance">Vertical position innovation test ratio.</field>
      <field type="float" name="compass_variance">Compass innovation test ratio.</field>
      <field type="float" name="terrain_alt_variance">Terrain altitude innovation test ratio.</field>
      <extensions/>
      <field type="float" name="airspeed_variance">Airspeed innovation test ratio.</field>
    </message>
    <message id="42900" name="PPS_EDGE">
      <description>A pulse-per-second edge captured on the sender's clock. The edge marks the start of GPS second gps_tow_s of week gps_week exactly, so it binds the sender's clock to GPS time. Sent once per edge, after the GPS receiver has reported which second the edge belongs to.</description>
      <field type="uint64_t" name="time_usec" units="us">Time of the captured edge on the sender's clock (the clock its other messages are stamped on when source is 0).</field>
      <field type="uint16_t" name="gps_week">GPS week number of the second the edge marks.</field>
      <field type="uint32_t" name="gps_tow_s" units="s">Whole GPS second of week the edge marks.</field>
      <field type="uint8_t" name="source">Which clock captured the edge: 0 = the sender's own clock; 1-255 = further clocks or boards of the same sender.</field>
    </message>
  </messages>
</mavlink>
