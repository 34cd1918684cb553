"""rosbag2 (Jazzy) MCAP bags in pure Python: no rclpy import anywhere in this package.

* :class:`BagWriter` writes a bag directory that ``ros2 bag``, Foxglove and ``rosbags`` read;
* :class:`BagReader` reads it back (also bags whose writer was killed);
* :func:`bag_info` / :func:`format_info` are ``ros2 bag info``;
* :func:`reindex` repairs a bag whose writer died;
* :class:`BagLock` keeps a second run off a bag directory in use;
* :func:`message_definition` builds the ``ros2msg`` schema text rosbag2 stores.
"""
from .info import bag_info, format_info
from .lock import BagLock
from .msgdefs import MessageDefinitionError, message_definition, type_description_hash
from .reader import BagMessage, BagReader, TopicInfo, UnsafeBagError, one_line
from .reindex import reindex
from .writer import BagError, BagWriter, QosProfile, QosTime, dump_qos_profiles, load_qos_profiles

__all__ = [
    'BagError',
    'BagLock',
    'BagMessage',
    'BagReader',
    'BagWriter',
    'MessageDefinitionError',
    'QosProfile',
    'QosTime',
    'TopicInfo',
    'UnsafeBagError',
    'bag_info',
    'dump_qos_profiles',
    'format_info',
    'load_qos_profiles',
    'message_definition',
    'one_line',
    'reindex',
    'type_description_hash',
]
