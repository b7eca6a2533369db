<!--
  The swarm: a detector per UAV (namespaces uav1 .. uavN), the fusion node and, optionally, a
  recorder (atr record) of what they publish.

    ros2 launch atr_ros swarm.launch.xml uavs:=3 record:=true bag:=swarm.mcap
    atr launch swarm.launch.xml uavs:=3 record:=true bag:=swarm.mcap       (the same file)

  ROS 2 Jazzy's launch XML has no loop, so the file holds one include per UAV up to 6, each
  started when uavs is at least its number. Each include is in its own group, so the arguments
  it sets stay there (an include alone sets them in the including scope).
-->
<launch>
  <arg name="uavs" default="3" description="number of UAVs, 1 to 6: namespaces uav1 .. uavN"/>
  <arg name="detector_params" default="$(find-pkg-share atr_ros)/config/detector.yaml"
       description="the detectors' params file (one file for all; per-UAV sections /uavN/detector: work)"/>
  <arg name="fusion_params" default="$(find-pkg-share atr_ros)/config/fusion.yaml" description="the fusion's params file"/>
  <arg name="record" default="false" description="also start atr record"/>
  <arg name="bag" default="swarm.mcap" description="the recorder's output bag"/>
  <arg name="record_exclude" default="/camera/|/pose$|/annotated$|/atr/classes$|/rosout$|/parameter_events$"
       description="topics the recorder leaves out (a regular expression, re.search)"/>
  <arg name="use_fastdds_profile" default="true"
       description="set FASTRTPS_DEFAULT_PROFILES_FILE to fastdds_profile for every process started here"/>
  <arg name="fastdds_profile" default="$(find-pkg-share atr_ros)/config/fastdds.xml"
       description="the Fast DDS profile (large images through shared memory)"/>

  <set_env name="FASTRTPS_DEFAULT_PROFILES_FILE" value="$(var fastdds_profile)" if="$(var use_fastdds_profile)"/>
  <!-- first, so it is stopped last and closes its bag once nothing publishes any more -->
  <node pkg="atr_ros" exec="atr" name="recorder" output="screen" if="$(var record)"
        args="record -o $(var bag) --all --exclude $(var record_exclude)"/>
  <group if="$(eval '$(var uavs) >= 1')">
    <include file="$(find-pkg-share atr_ros)/launch/detector.launch.xml">
      <arg name="namespace" value="uav1"/>
      <arg name="params_file" value="$(var detector_params)"/>
      <arg name="use_fastdds_profile" value="false"/>
    </include>
  </group>
  <group if="$(eval '$(var uavs) >= 2')">
    <include file="$(find-pkg-share atr_ros)/launch/detector.launch.xml">
      <arg name="namespace" value="uav2"/>
      <arg name="params_file" value="$(var detector_params)"/>
      <arg name="use_fastdds_profile" value="false"/>
    </include>
  </group>
  <group if="$(eval '$(var uavs) >= 3')">
    <include file="$(find-pkg-share atr_ros)/launch/detector.launch.xml">
      <arg name="namespace" value="uav3"/>
      <arg name="params_file" value="$(var detector_params)"/>
      <arg name="use_fastdds_profile" value="false"/>
    </include>
  </group>
  <group if="$(eval '$(var uavs) >= 4')">
    <include file="$(find-pkg-share atr_ros)/launch/detector.launch.xml">
      <arg name="namespace" value="uav4"/>
      <arg name="params_file" value="$(var detector_params)"/>
      <arg name="use_fastdds_profile" value="false"/>
    </include>
  </group>
  <group if="$(eval '$(var uavs) >= 5')">
    <include file="$(find-pkg-share atr_ros)/launch/detector.launch.xml">
      <arg name="namespace" value="uav5"/>
      <arg name="params_file" value="$(var detector_params)"/>
      <arg name="use_fastdds_profile" value="false"/>
    </include>
  </group>
  <group if="$(eval '$(var uavs) >= 6')">
    <include file="$(find-pkg-share atr_ros)/launch/detector.launch.xml">
      <arg name="namespace" value="uav6"/>
      <arg name="params_file" value="$(var detector_params)"/>
      <arg name="use_fastdds_profile" value="false"/>
    </include>
  </group>
  <node pkg="atr_ros" exec="fusion" name="fusion" output="screen">
    <param from="$(var fusion_params)"/>
  </node>
</launch>
