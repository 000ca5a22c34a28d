<!--
Reach scene: the Panda of panda.xml and a goal point for the rod tip. The goal is a mocap body
carrying only a site, so it adds no degree of freedom, no mass and no contact; tasks move it by
writing MjData.mocap_pos.
-->
<mujoco model="panda_reach">
  <include file="panda.xml"/>
  <worldbody>
    <body name="goal" mocap="true" pos="0.5 0 0.3">
      <site name="goal" size="0.02" rgba="0 0.8 0 0.5"/>
    </body>
  </worldbody>
</mujoco>
