"""usv_docking: autonomous visual docking for an unmanned surface vehicle.

The library lives in this package (no rospy import in the maths, framing,
control and I/O-format modules); the ROS nodes in ``scripts/`` are thin glue.
"""

# The generated messages (usv_docking.msg) live in the catkin devel/install
# space, the hand-written modules here: let both halves form one package.
__path__ = __import__("pkgutil").extend_path(__path__, __name__)

__version__ = "0.1.0"
