"""The AR headset as a mapping sensor: meshes, alignment to the robot map, the virtual 3D LiDAR."""
