#!/usr/bin/env python3
"""Golden CDR bytes and RIHS01 hashes from an implementation independent of the crate's:
the `rosbags` library (pip install rosbags; checked with 0.11.9), its Jazzy type store.
Prints the Rust constants that tests/golden.rs holds; run it again to check them."""
import numpy as np
from rosbags.typesys import Stores, get_typestore

ts = get_typestore(Stores.ROS2_JAZZY)
T = ts.types


def hdr(sec, nanosec, frame):
    return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec), frame_id=frame)


def pose(x, y, z, qz, qw):
    return T['geometry_msgs/msg/Pose'](
        position=T['geometry_msgs/msg/Point'](x=x, y=y, z=z),
        orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=qz, w=qw))


def vec(x, y, z):
    return T['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)


ps = T['geometry_msgs/msg/PoseStamped'](header=hdr(12, 500, 'world'), pose=pose(1.5, -2.25, 0.0, 0.5, 0.75))
samples = {
    'POSE_STAMPED': ('geometry_msgs/msg/PoseStamped', ps),
    'TWIST': ('geometry_msgs/msg/Twist', T['geometry_msgs/msg/Twist'](linear=vec(0.25, 0.0, 0.0), angular=vec(0.0, 0.0, -0.5))),
    'FLOAT64': ('std_msgs/msg/Float64', T['std_msgs/msg/Float64'](data=0.125)),
    'ODOMETRY': ('nav_msgs/msg/Odometry', T['nav_msgs/msg/Odometry'](
        header=hdr(3, 7, 'odom'), child_frame_id='robot1/base_link',
        pose=T['geometry_msgs/msg/PoseWithCovariance'](pose=pose(0.5, 0.25, 0.0, 0.0, 1.0), covariance=np.arange(36, dtype=np.float64)),
        twist=T['geometry_msgs/msg/TwistWithCovariance'](twist=T['geometry_msgs/msg/Twist'](linear=vec(0.2, 0.0, 0.0), angular=vec(0.0, 0.0, 0.1)), covariance=np.zeros(36, dtype=np.float64)))),
    'PATH': ('nav_msgs/msg/Path', T['nav_msgs/msg/Path'](header=hdr(1, 2, 'world'), poses=[ps, ps])),
    'TF_MESSAGE': ('tf2_msgs/msg/TFMessage', T['tf2_msgs/msg/TFMessage'](transforms=[T['geometry_msgs/msg/TransformStamped'](
        header=hdr(4, 5, 'world'), child_frame_id='robot2/base_link',
        transform=T['geometry_msgs/msg/Transform'](translation=vec(1.0, 2.0, 0.0), rotation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.5, w=0.75)))])),
    'DIAGNOSTIC_ARRAY': ('diagnostic_msgs/msg/DiagnosticArray', T['diagnostic_msgs/msg/DiagnosticArray'](header=hdr(9, 0, ''), status=[
        T['diagnostic_msgs/msg/DiagnosticStatus'](level=2, name='robot-bridge-1', message='critical: no command', hardware_id='robot1',
            values=[T['diagnostic_msgs/msg/KeyValue'](key='battery', value='16.7'), T['diagnostic_msgs/msg/KeyValue'](key='armed', value='false')])])),
    'COMPRESSED_IMAGE': ('sensor_msgs/msg/CompressedImage', T['sensor_msgs/msg/CompressedImage'](header=hdr(6, 1, 'camera'), format='png', data=np.array([0x89, 0x50, 0x4e, 0x47, 0x0d], dtype=np.uint8))),
}
for name, (typ, msg) in samples.items():
    b = bytes(ts.serialize_cdr(msg, typ))
    print(f'const {name}: &str = "{b.hex()}";')
for typ in ['builtin_interfaces/msg/Time', 'std_msgs/msg/Header', 'std_msgs/msg/Float64', 'std_msgs/msg/String', 'geometry_msgs/msg/Point',
            'geometry_msgs/msg/Vector3', 'geometry_msgs/msg/Quaternion', 'geometry_msgs/msg/Pose', 'geometry_msgs/msg/PoseStamped',
            'geometry_msgs/msg/Twist', 'geometry_msgs/msg/PoseWithCovariance', 'geometry_msgs/msg/TwistWithCovariance',
            'nav_msgs/msg/Odometry', 'nav_msgs/msg/Path', 'geometry_msgs/msg/Transform', 'geometry_msgs/msg/TransformStamped',
            'tf2_msgs/msg/TFMessage', 'diagnostic_msgs/msg/KeyValue', 'diagnostic_msgs/msg/DiagnosticStatus',
            'diagnostic_msgs/msg/DiagnosticArray', 'sensor_msgs/msg/CompressedImage']:
    print(f'    ("{typ}", "{ts.hash_rihs01(typ)}"),')
