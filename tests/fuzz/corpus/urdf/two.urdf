<robot name="r"><link name="a"/><link name="tip"/>
<joint name="j" type="revolute"><parent link="a"/><child link="tip"/><origin xyz="0 0 0.1" rpy="0 0 0"/>
<axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1"/></joint></robot>
