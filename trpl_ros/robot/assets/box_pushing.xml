<!--
Box-pushing scene (thesis app. B.2.2, geometry of the reference implementation the thesis'
figures come from): the Panda of panda.xml, a table whose top surface is the plane z = -0.01 m
of the robot base frame, and an open box (a 0.1 x 0.1 x 0.02 m base plate of 2 kg with four thin
0.09 m walls of 1 g each) on a free joint `box_joint`, starting at (0.4, 0.3). The goal is a
mocap body with sites only (visualisation; no contact, no mass).

Contact filter (contype / conaffinity bits): bit 1 = table, bit 2 = rod. The table (contype 0,
conaffinity 3) touches the box base (contype 1) and the rod (contype 2); the box base and walls
(conaffinity 2) touch the rod. Nothing else collides: no arm self-collision, no arm-table, no
wall-table contact (the walls end 3.5 mm above the base plate's bottom).
Friction 0.3 for the box (priority 1, so it wins against the table's and the rod's values).
-->
<mujoco model="panda_box_pushing">
  <include file="panda.xml"/>
  <worldbody>
    <geom name="table" type="plane" pos="0.45 0 -0.01" size="0.6 0.75 0.01" contype="0"
          conaffinity="3" rgba="0.55 0.45 0.35 1"/>
    <body name="box" pos="0.4 0.3 0">
      <joint name="box_joint" type="free"/>
      <geom name="box_base" type="box" size="0.05 0.05 0.01" mass="2.0" friction="0.3 0.001 0.0001"
            priority="1" contype="1" conaffinity="2" rgba="0.8 0.1 0.1 1"/>
      <geom name="box_wall_px" type="box" pos="0.05 0 0.0485" size="0.005 0.05 0.045" mass="0.001"
            friction="0.3 0.001 0.0001" priority="1" contype="0" conaffinity="2" rgba="0.1 0.1 0.8 1"/>
      <geom name="box_wall_py" type="box" pos="0 0.05 0.0485" size="0.05 0.005 0.045" mass="0.001"
            friction="0.3 0.001 0.0001" priority="1" contype="0" conaffinity="2" rgba="0.8 0.1 0.1 1"/>
      <geom name="box_wall_nx" type="box" pos="-0.05 0 0.0485" size="0.005 0.05 0.045" mass="0.001"
            friction="0.3 0.001 0.0001" priority="1" contype="0" conaffinity="2" rgba="0.8 0.1 0.1 1"/>
      <geom name="box_wall_ny" type="box" pos="0 -0.05 0.0485" size="0.05 0.005 0.045" mass="0.001"
            friction="0.3 0.001 0.0001" priority="1" contype="0" conaffinity="2" rgba="0.8 0.1 0.1 1"/>
      <site name="box" size="0.005"/>
    </body>
    <body name="goal" mocap="true" pos="0.5 0 0">
      <site name="goal" type="box" size="0.05 0.05 0.01" rgba="0 0.8 0 0.3"/>
      <site name="goal_x" type="box" pos="0.05 0 0.0485" size="0.005 0.05 0.045" rgba="0 0 1 0.4"/>
    </body>
  </worldbody>
</mujoco>
