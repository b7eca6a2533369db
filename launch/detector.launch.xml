<!--
  One detector for one UAV (one namespace).

    ros2 launch atr_ros detector.launch.xml namespace:=uav2 params_file:=/path/to/detector.yaml
    atr launch detector.launch.xml namespace:=uav2            (the same file, without ros2 launch)

  The camera driver publishes NAMESPACE/camera/image_raw and NAMESPACE/camera/camera_info, the
  autopilot NAMESPACE/pose; the remap arguments point the detector at other names. The Fast DDS
  profile (config/fastdds.xml: a shared-memory segment that holds large images) is set for the
  processes this file starts; the camera driver needs it as well (docs/detector.md, "Large images").
-->
<launch>
  <arg name="namespace" default="uav1" description="the UAV's namespace: topics are /NAMESPACE/camera/image_raw, ..."/>
  <arg name="params_file" default="$(find-pkg-share atr_ros)/config/detector.yaml"
       description="the detector's ROS 2 params file (config/detector.yaml documents every parameter)"/>
  <arg name="image" default="camera/image_raw" description="the camera image topic (relative to the namespace)"/>
  <arg name="camera_info" default="camera/camera_info" description="the camera_info topic"/>
  <arg name="pose" default="pose" description="the camera's (or the body's, see camera_mount) pose topic"/>
  <arg name="use_fastdds_profile" default="true"
       description="set FASTRTPS_DEFAULT_PROFILES_FILE to fastdds_profile for the processes started here"/>
  <arg name="fastdds_profile" default="$(find-pkg-share atr_ros)/config/fastdds.xml"
       description="the Fast DDS profile (large images through shared memory)"/>

  <set_env name="FASTRTPS_DEFAULT_PROFILES_FILE" value="$(var fastdds_profile)" if="$(var use_fastdds_profile)"/>
  <node pkg="atr_ros" exec="detector" name="detector" namespace="$(var namespace)" output="screen">
    <param from="$(var params_file)"/>
    <remap from="camera/image_raw" to="$(var image)"/>
    <remap from="camera/camera_info" to="$(var camera_info)"/>
    <remap from="pose" to="$(var pose)"/>
  </node>
</launch>
