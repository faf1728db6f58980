from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Detector(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DETECTOR_UNSPECIFIED: _ClassVar[Detector]
    DETECTOR_ONNX: _ClassVar[Detector]
    DETECTOR_HOUGH: _ClassVar[Detector]
    DETECTOR_DEPTH: _ClassVar[Detector]
    DETECTOR_SIMULATED: _ClassVar[Detector]
    DETECTOR_LIDAR: _ClassVar[Detector]
    DETECTOR_LIDAR2D: _ClassVar[Detector]

class RejectReason(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    REJECT_NONE: _ClassVar[RejectReason]
    REJECT_NOT_FOUND: _ClassVar[RejectReason]
    REJECT_BORDER: _ClassVar[RejectReason]
    REJECT_POOR_FIT: _ClassVar[RejectReason]
    REJECT_RADIUS_INCONSISTENT: _ClassVar[RejectReason]
    REJECT_LOW_CONFIDENCE: _ClassVar[RejectReason]
    REJECT_DECODE_ERROR: _ClassVar[RejectReason]
    REJECT_TIME_BUDGET: _ClassVar[RejectReason]
    REJECT_OTHER: _ClassVar[RejectReason]
DETECTOR_UNSPECIFIED: Detector
DETECTOR_ONNX: Detector
DETECTOR_HOUGH: Detector
DETECTOR_DEPTH: Detector
DETECTOR_SIMULATED: Detector
DETECTOR_LIDAR: Detector
DETECTOR_LIDAR2D: Detector
REJECT_NONE: RejectReason
REJECT_NOT_FOUND: RejectReason
REJECT_BORDER: RejectReason
REJECT_POOR_FIT: RejectReason
REJECT_RADIUS_INCONSISTENT: RejectReason
REJECT_LOW_CONFIDENCE: RejectReason
REJECT_DECODE_ERROR: RejectReason
REJECT_TIME_BUDGET: RejectReason
REJECT_OTHER: RejectReason

class BallObservation(_message.Message):
    __slots__ = ("sensor", "source_stamp_ns", "frame_index", "detected", "reject_reason", "reject_detail", "detector", "confidence", "centre_x_px", "centre_y_px", "radius_px", "centre_m", "covariance_m2", "fit_residual", "frame_id", "alt_centre_m", "alt_covariance_m2")
    SENSOR_FIELD_NUMBER: _ClassVar[int]
    SOURCE_STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    DETECTED_FIELD_NUMBER: _ClassVar[int]
    REJECT_REASON_FIELD_NUMBER: _ClassVar[int]
    REJECT_DETAIL_FIELD_NUMBER: _ClassVar[int]
    DETECTOR_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    CENTRE_X_PX_FIELD_NUMBER: _ClassVar[int]
    CENTRE_Y_PX_FIELD_NUMBER: _ClassVar[int]
    RADIUS_PX_FIELD_NUMBER: _ClassVar[int]
    CENTRE_M_FIELD_NUMBER: _ClassVar[int]
    COVARIANCE_M2_FIELD_NUMBER: _ClassVar[int]
    FIT_RESIDUAL_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    ALT_CENTRE_M_FIELD_NUMBER: _ClassVar[int]
    ALT_COVARIANCE_M2_FIELD_NUMBER: _ClassVar[int]
    sensor: str
    source_stamp_ns: int
    frame_index: int
    detected: bool
    reject_reason: RejectReason
    reject_detail: str
    detector: Detector
    confidence: float
    centre_x_px: float
    centre_y_px: float
    radius_px: float
    centre_m: _containers.RepeatedScalarFieldContainer[float]
    covariance_m2: _containers.RepeatedScalarFieldContainer[float]
    fit_residual: float
    frame_id: str
    alt_centre_m: _containers.RepeatedScalarFieldContainer[float]
    alt_covariance_m2: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, sensor: _Optional[str] = ..., source_stamp_ns: _Optional[int] = ..., frame_index: _Optional[int] = ..., detected: _Optional[bool] = ..., reject_reason: _Optional[_Union[RejectReason, str]] = ..., reject_detail: _Optional[str] = ..., detector: _Optional[_Union[Detector, str]] = ..., confidence: _Optional[float] = ..., centre_x_px: _Optional[float] = ..., centre_y_px: _Optional[float] = ..., radius_px: _Optional[float] = ..., centre_m: _Optional[_Iterable[float]] = ..., covariance_m2: _Optional[_Iterable[float]] = ..., fit_residual: _Optional[float] = ..., frame_id: _Optional[str] = ..., alt_centre_m: _Optional[_Iterable[float]] = ..., alt_covariance_m2: _Optional[_Iterable[float]] = ...) -> None: ...

class BallGroundTruth(_message.Message):
    __slots__ = ("stamp_ns", "centre_ref_m", "radius_m", "frame_id")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    CENTRE_REF_M_FIELD_NUMBER: _ClassVar[int]
    RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    centre_ref_m: _containers.RepeatedScalarFieldContainer[float]
    radius_m: float
    frame_id: str
    def __init__(self, stamp_ns: _Optional[int] = ..., centre_ref_m: _Optional[_Iterable[float]] = ..., radius_m: _Optional[float] = ..., frame_id: _Optional[str] = ...) -> None: ...

class SensorCalibration(_message.Message):
    __slots__ = ("parent_frame", "child_frame", "parent_from_child", "t_m", "quat_xyzw", "method", "points_used", "residual_mean", "residual_std", "residual_rms_m")
    PARENT_FRAME_FIELD_NUMBER: _ClassVar[int]
    CHILD_FRAME_FIELD_NUMBER: _ClassVar[int]
    PARENT_FROM_CHILD_FIELD_NUMBER: _ClassVar[int]
    T_M_FIELD_NUMBER: _ClassVar[int]
    QUAT_XYZW_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    POINTS_USED_FIELD_NUMBER: _ClassVar[int]
    RESIDUAL_MEAN_FIELD_NUMBER: _ClassVar[int]
    RESIDUAL_STD_FIELD_NUMBER: _ClassVar[int]
    RESIDUAL_RMS_M_FIELD_NUMBER: _ClassVar[int]
    parent_frame: str
    child_frame: str
    parent_from_child: _containers.RepeatedScalarFieldContainer[float]
    t_m: _containers.RepeatedScalarFieldContainer[float]
    quat_xyzw: _containers.RepeatedScalarFieldContainer[float]
    method: str
    points_used: int
    residual_mean: float
    residual_std: float
    residual_rms_m: float
    def __init__(self, parent_frame: _Optional[str] = ..., child_frame: _Optional[str] = ..., parent_from_child: _Optional[_Iterable[float]] = ..., t_m: _Optional[_Iterable[float]] = ..., quat_xyzw: _Optional[_Iterable[float]] = ..., method: _Optional[str] = ..., points_used: _Optional[int] = ..., residual_mean: _Optional[float] = ..., residual_std: _Optional[float] = ..., residual_rms_m: _Optional[float] = ...) -> None: ...

class Calibration(_message.Message):
    __slots__ = ("stamp_ns", "reference", "sensors", "source_log", "parameters_json")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_FIELD_NUMBER: _ClassVar[int]
    SENSORS_FIELD_NUMBER: _ClassVar[int]
    SOURCE_LOG_FIELD_NUMBER: _ClassVar[int]
    PARAMETERS_JSON_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    reference: str
    sensors: _containers.RepeatedCompositeFieldContainer[SensorCalibration]
    source_log: str
    parameters_json: str
    def __init__(self, stamp_ns: _Optional[int] = ..., reference: _Optional[str] = ..., sensors: _Optional[_Iterable[_Union[SensorCalibration, _Mapping]]] = ..., source_log: _Optional[str] = ..., parameters_json: _Optional[str] = ...) -> None: ...

class SensorCaptureCounts(_message.Message):
    __slots__ = ("sensor", "frames_received", "frames_written", "frames_dropped", "drop_detail")
    SENSOR_FIELD_NUMBER: _ClassVar[int]
    FRAMES_RECEIVED_FIELD_NUMBER: _ClassVar[int]
    FRAMES_WRITTEN_FIELD_NUMBER: _ClassVar[int]
    FRAMES_DROPPED_FIELD_NUMBER: _ClassVar[int]
    DROP_DETAIL_FIELD_NUMBER: _ClassVar[int]
    sensor: str
    frames_received: int
    frames_written: int
    frames_dropped: int
    drop_detail: str
    def __init__(self, sensor: _Optional[str] = ..., frames_received: _Optional[int] = ..., frames_written: _Optional[int] = ..., frames_dropped: _Optional[int] = ..., drop_detail: _Optional[str] = ...) -> None: ...

class CaptureSummary(_message.Message):
    __slots__ = ("stamp_ns", "sensors", "elapsed_s", "bytes_written")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SENSORS_FIELD_NUMBER: _ClassVar[int]
    ELAPSED_S_FIELD_NUMBER: _ClassVar[int]
    BYTES_WRITTEN_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    sensors: _containers.RepeatedCompositeFieldContainer[SensorCaptureCounts]
    elapsed_s: float
    bytes_written: int
    def __init__(self, stamp_ns: _Optional[int] = ..., sensors: _Optional[_Iterable[_Union[SensorCaptureCounts, _Mapping]]] = ..., elapsed_s: _Optional[float] = ..., bytes_written: _Optional[int] = ...) -> None: ...

class FrameSet(_message.Message):
    __slots__ = ("stamp_ns", "sensors", "frame_stamps_ns", "frame_indices", "sync")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SENSORS_FIELD_NUMBER: _ClassVar[int]
    FRAME_STAMPS_NS_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDICES_FIELD_NUMBER: _ClassVar[int]
    SYNC_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    sensors: _containers.RepeatedScalarFieldContainer[str]
    frame_stamps_ns: _containers.RepeatedScalarFieldContainer[int]
    frame_indices: _containers.RepeatedScalarFieldContainer[int]
    sync: str
    def __init__(self, stamp_ns: _Optional[int] = ..., sensors: _Optional[_Iterable[str]] = ..., frame_stamps_ns: _Optional[_Iterable[int]] = ..., frame_indices: _Optional[_Iterable[int]] = ..., sync: _Optional[str] = ...) -> None: ...
