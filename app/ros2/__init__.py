"""ROS 2 over Cyclone DDS with nothing of ROS installed: embody joins a ROS 2 graph from a plain pip install.

`messages` (ROS 2's message layouts as cyclonedds types, with ROS 2's DDS type names), `names` (topic names
resolved as a node resolves them, `rt/` on the wire), `qos` (ROS 2's QoS profiles as rmw_cyclonedds sets
them), `participant` (a domain participant from ROS_DOMAIN_ID, its readers and writers). It knows nothing of
robots: `app.robots.ros2_driver` drives an arm over it.
"""
