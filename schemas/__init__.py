"""ballcal log conventions: rig configuration, message schemas, MCAP reader/writer.

Depends on no other ballcal package. See ``schemas/README.md`` for topics.
"""

from ballcal.schemas import topics
from ballcal.schemas.errors import BallcalError, SchemaError
from ballcal.schemas.log import (
    LogMessage,
    LogReader,
    LogWriter,
    RecoveryReport,
    TopicInfo,
    message_classes,
    metadata_json,
    open_log,
    salvage_log,
)
from ballcal.schemas.messages import (
    camera_calibration,
    compressed_image,
    decode_image,
    frame_transform,
    frame_transforms,
    pose_of,
    raw_image,
    rig_transforms,
    stamp_ns_of,
)
from ballcal.schemas.rig import (
    BallSpec,
    DistortionModel,
    Modality,
    Pose,
    Rig,
    SensorSpec,
    SensorTopics,
    SourceSpec,
    SourceType,
    dump_rig,
    load_rig,
    parse_rig,
    rig_from_dict,
    rig_to_dict,
)
from ballcal.schemas.rigcheck import check_rig_file, rig_errors

__all__ = [
    "BallSpec",
    "BallcalError",
    "DistortionModel",
    "LogMessage",
    "LogReader",
    "LogWriter",
    "Modality",
    "Pose",
    "RecoveryReport",
    "Rig",
    "SchemaError",
    "SensorSpec",
    "SensorTopics",
    "SourceSpec",
    "SourceType",
    "TopicInfo",
    "camera_calibration",
    "check_rig_file",
    "compressed_image",
    "decode_image",
    "dump_rig",
    "frame_transform",
    "frame_transforms",
    "load_rig",
    "message_classes",
    "metadata_json",
    "open_log",
    "parse_rig",
    "pose_of",
    "raw_image",
    "rig_errors",
    "rig_from_dict",
    "rig_to_dict",
    "rig_transforms",
    "salvage_log",
    "stamp_ns_of",
    "topics",
]
