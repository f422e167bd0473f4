<launch>
  <!-- The classifying node, `clfusion ros classify` (docs/ros.md): one JSON prediction per
       grasp window on /clfusion/prediction (std_msgs/String). Remap its topics around an
       <include> of this file, e.g. <remap from="/clfusion/vision" to="/usb_cam/image_raw"/>. -->
  <arg name="model" doc="a model folder made by clfusion fit (required)"/>
  <arg name="node_name" default="clfusion_classifier" doc="the node's name"/>
  <arg name="window" default="15.0" doc="window length (s) while no actuation arrives"/>
  <arg name="threshold" default="0.5" doc="actuation above it closes the finger"/>
  <arg name="max_frames" default="300" doc="frames kept per window and frames domain"/>
  <arg name="threads" default="1" doc="torch/BLAS threads"/>
  <node pkg="clfusion" type="clfusion_ros" name="$(arg node_name)" output="screen"
        required="true" args="classify --model $(arg model) --threads $(arg threads)">
    <param name="window" value="$(arg window)"/>
    <param name="threshold" value="$(arg threshold)"/>
    <param name="max_frames" value="$(arg max_frames)"/>
  </node>
</launch>
