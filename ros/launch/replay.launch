<launch>
  <!-- A demo without a robot (docs/ros.md): the classifying node, and `clfusion ros publish`
       replaying a manifest folder group by group at the real rates (10 Hz readings, 20 Hz
       frames, 0.2 Hz actuation) once the classifier subscribes; the publisher ends when the
       folder is replayed, the classifier runs on. -->
  <arg name="model" doc="a model folder made by clfusion fit (required)"/>
  <arg name="data" doc="a manifest folder to replay (required)"/>
  <arg name="publish_args" default="" doc="more `clfusion ros publish` options, e.g. --split test"/>
  <include file="$(find clfusion)/launch/classifier.launch">
    <arg name="model" value="$(arg model)"/>
  </include>
  <node pkg="clfusion" type="clfusion_ros" name="clfusion_replay" output="screen"
        args="publish --data $(arg data) --subscribers 1 $(arg publish_args)"/>
</launch>
