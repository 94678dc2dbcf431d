"""MCAP bags as rosbag2 writes them (profile ros2, ros2msg schemas, CDR): write, read, recover.

ROS-free: the .msg files are found through AMENT_PREFIX_PATH (the ament index is a folder
layout), messages are never deserialised with the installed types, and sequence numbers
are read with mcap_ros2's decoder built from the bag's own schema. The recorder and the
player (bag_recorder, bag_player) add the ROS side; `delta bag info` is all here.

This module is the library's one import: it re-exports the names of the modules that do
each job, so callers import `delta_bringup.bagfile` and need not know the split:
bag_errors (the BagError family), bag_format (rosbag2's layout, type names, ros2msg
definitions), bag_qos (offered QoS profiles in channel metadata), bag_writer (BagWriter),
bag_reader (BagReader), bag_seq (seq_reader, SeqTracker), bag_info (`delta bag info`'s
analysis and text) and bag_cli (the `delta bag` command line).

Crash safety: the writer sends every finished chunk straight to the kernel (no user-space
buffer), so a recorder killed with SIGKILL leaves a file whose complete chunks can all be
read back by `BagReader`, which walks the records itself and stops cleanly at the cut.

Full disk: the writer stops before the file could run out of room for its own ending
(see `BagWriter`), so a recording that fills the disk or reaches a file-size limit ends
as a complete file holding every message accepted before the stop.
"""

from delta_bringup.bag_cli import BAG_COMMANDS, bag_main, EXIT_INCOMPLETE, info_main
from delta_bringup.bag_errors import (
    BagError,
    BagExistsError,
    BagNotFoundError,
    BagWriteError,
    DefinitionNotFoundError,
    DiskFullError,
    NotMcapError,
    TypeNotInstalledError,
    UnknownTopicError,
)
from delta_bringup.bag_format import (
    ament_prefixes,
    DEFINITION_SEPARATOR,
    HARDWARE_STATE_TYPE,
    import_message_type,
    MCAP_MAGIC,
    message_definition,
    MESSAGE_ENCODING,
    normalize_type_name,
    package_share_directory,
    PROFILE,
    RECORDER_METADATA,
    ROSBAG2_METADATA,
    SCHEMA_ENCODING,
    size_text,
    split_type_name,
)
from delta_bringup.bag_info import bag_info, BagInfo, format_info, info_json, TopicSummary
from delta_bringup.bag_qos import (
    adapt_to_offers,
    BEST_EFFORT,
    parse_qos_profiles,
    qos_profiles_yaml,
    QosOffer,
    RELIABLE,
    TRANSIENT_LOCAL,
    VOLATILE,
)
from delta_bringup.bag_reader import BagMessage, BagReader, read_messages, ReadReport
from delta_bringup.bag_seq import seq_reader, SeqTracker
from delta_bringup.bag_writer import (
    _KernelFile,
    BagWriter,
    CHUNK_SIZE_RANGE,
    compressed_bound,
    COMPRESSIONS,
    DEFAULT_CHUNK_SIZE,
    DEFAULT_TAIL_RESERVE,
    TopicCount,
)

__all__ = [
    'BAG_COMMANDS', 'BEST_EFFORT', 'BagError', 'BagExistsError', 'BagInfo', 'BagMessage',
    'BagNotFoundError', 'BagReader', 'BagWriteError', 'BagWriter', 'CHUNK_SIZE_RANGE',
    'COMPRESSIONS', 'DEFAULT_CHUNK_SIZE', 'DEFAULT_TAIL_RESERVE', 'DEFINITION_SEPARATOR',
    'DefinitionNotFoundError', 'DiskFullError', 'EXIT_INCOMPLETE', 'HARDWARE_STATE_TYPE',
    'MCAP_MAGIC', 'MESSAGE_ENCODING', 'NotMcapError', 'PROFILE', 'QosOffer',
    'RECORDER_METADATA', 'RELIABLE', 'ROSBAG2_METADATA', 'ReadReport', 'SCHEMA_ENCODING',
    'SeqTracker', 'TRANSIENT_LOCAL', 'TopicCount', 'TopicSummary', 'TypeNotInstalledError',
    'UnknownTopicError', 'VOLATILE', '_KernelFile', 'adapt_to_offers', 'ament_prefixes',
    'bag_info', 'bag_main', 'compressed_bound', 'format_info', 'import_message_type',
    'info_json', 'info_main', 'message_definition', 'normalize_type_name',
    'package_share_directory', 'parse_qos_profiles', 'qos_profiles_yaml', 'read_messages',
    'seq_reader', 'size_text', 'split_type_name',
]
