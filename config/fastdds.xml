<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (rmw_fastrtps_cpp, ROS 2 Jazzy: Fast DDS 2.14) profile for the processes of one UAV:
  the camera driver (or `atr play`), the detector, the fusion and the recorder. The launch files
  set FASTRTPS_DEFAULT_PROFILES_FILE to this file; export it for processes started otherwise,
  the camera driver above all: the writer's segment is the one that has to hold an image.

  Why: on one host Fast DDS moves samples through shared memory, in a 512 KiB segment per
  participant by default. A sample larger than the segment (640x480 rgb8 is 900 KiB) is sent in
  fragments that must all fit in the writer's segment before the reader frees them; the ones
  that do not are dropped, so a best-effort reader (the detector's image subscription) never
  completes the sample, while a reliable reader has the lost fragments sent again. Measured in
  docs/detector.md ("Large images"): with the default segment a best-effort reader got 0 of 3
  images of 0.9 MB and larger from a reliable writer; with this 16 MiB segment, every one up to
  1920x1080 rgb8 (6.2 MB). The segment is memory-mapped from /dev/shm and only the pages written
  are used.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>atr_ros_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>atr_ros_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="atr_ros_large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>atr_ros_shm</transport_id>
        <transport_id>atr_ros_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
