"""Bag input/output without a ROS graph: reading, message ↔ numpy, CameraInfo YAML, writing.

Everything here uses `rosbags <https://gitlab.com/ternaris/rosbags>`_ and its typestore of ROS 2
Jazzy message definitions (``Stores.ROS2_JAZZY``), never rclpy, so it works on any machine and the
bags it writes carry the Jazzy definitions that ``ros2 bag play`` and Foxglove expect.

Readable inputs (:func:`resolve_bag_path`):

* a ROS 2 bag directory (``metadata.yaml`` + ``*.db3`` or ``*.mcap``), or one storage file inside
  such a directory;
* a ROS 1 ``.bag`` file.

Time stamps are integer nanoseconds: ``stamp_ns`` is a message header's stamp, ``log_ns`` the time
at which the bag recorded the message.
"""

from __future__ import annotations

import contextlib
import math
import shutil
import struct
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from pipeline_servo.control.features import BorderPoints, border_points_from_xyz

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
"""Typestore with the ROS 2 Jazzy message definitions (used for every message written)."""

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POLYGON_STAMPED_TYPE = "geometry_msgs/msg/PolygonStamped"
IMAGE_TYPES = (IMAGE_TYPE, COMPRESSED_IMAGE_TYPE)

STORAGE_SUFFIXES = {".db3": "sqlite3", ".mcap": "mcap"}
ROSBAG2_VERSION = 9
"""rosbag2 metadata version written (the one of Jazzy's rosbag2)."""


class BagError(RuntimeError):
    """Base class of the errors of this module; the message is meant for the user."""


class BagOpenError(BagError):
    """The input is missing, is not a bag, or cannot be opened (corrupt header or index)."""


class BagReadError(BagError):
    """The bag broke while reading it (truncated file, corrupt chunk or database page)."""


class TopicSelectionError(BagError):
    """No image topic, several without a choice, or a requested topic that is not there."""


class IntrinsicsError(BagError):
    """Camera intrinsics missing, malformed, or with an unsupported distortion model."""


class ParamsFileError(BagError):
    """A ROS parameter file that cannot be read or holds no section for the node."""


class FrameDecodeError(ValueError):
    """One message cannot be turned into an image (counted and skipped by the callers)."""


class OutputExistsError(BagError):
    """The output path exists and overwriting was not allowed."""


# The readers of rosbags (and sqlite/apsw, zstd, lz4 under them) raise many exception types on
# damaged files (ReaderError, apsw.CorruptError, struct.error, MemoryError on a garbage record
# length, ...). Only calls into the reader are wrapped, so every Exception there is the bag's.
_READER_FAILURES: tuple[type[BaseException], ...] = (Exception,)


# --------------------------------------------------------------------------------------------
# Opening bags


def resolve_bag_path(path: str | Path) -> Path:
    """Return the path ``AnyReader`` opens for ``path``, or raise :class:`BagOpenError`.

    Accepts a rosbag2 directory (with ``metadata.yaml``), a ``.db3``/``.mcap`` file inside one
    (its directory is returned), or a ROS 1 ``.bag`` file. A ``.mcap`` file without
    ``metadata.yaml`` (stand-alone, or a directory holding exactly one, as a recorder that died
    leaves it) is returned as is: :func:`open_bag` reads it with :class:`McapSalvageReader`.
    """
    p = Path(path)
    if not p.exists():
        raise BagOpenError(f"input bag {str(p)!r} does not exist")
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            return p
        mcaps = sorted(p.glob("*.mcap"))
        if len(mcaps) == 1:  # a recording whose writer died before writing metadata.yaml
            return mcaps[0]
        storage = sorted(x.name for x in p.iterdir() if x.suffix in STORAGE_SUFFIXES)
        hint = f" (it holds {', '.join(storage)}, but no metadata.yaml)" if storage else ""
        fix = "; `ros2 bag reindex` can rebuild it" if storage else ""
        raise BagOpenError(
            f"{str(p)!r} is not a ROS 2 bag directory: no metadata.yaml{hint}{fix}"
        )
    if p.suffix == ".bag":
        return p
    if p.suffix in STORAGE_SUFFIXES:
        if (p.parent / "metadata.yaml").is_file():
            return p.parent
        if p.suffix == ".mcap":  # stand-alone MCAP: read it sequentially
            return p
        raise BagOpenError(
            f"{str(p)!r} is a ROS 2 storage file without the metadata.yaml of its bag directory"
        )
    raise BagOpenError(
        f"{str(p)!r} is not a bag: expected a ROS 2 bag directory, a .db3/.mcap file inside one, "
        "or a ROS 1 .bag file"
    )


@contextlib.contextmanager
def open_bag(path: str | Path) -> Iterator[AnyReader]:
    """Open a bag for reading (context manager); raise :class:`BagOpenError` when it cannot.

    Bags without embedded message definitions are read with the Jazzy typestore. An MCAP file
    that rosbags refuses (no footer or summary: a truncated recording) is scanned record by
    record with :class:`McapSalvageReader`, whose ``broken`` attribute then says where the
    usable data end.
    """
    resolved = resolve_bag_path(path)
    reader: Any
    try:
        if resolved.suffix == ".mcap":
            reader = McapSalvageReader(resolved)
        else:
            reader = AnyReader([resolved], default_typestore=TYPESTORE)
            reader.open()
    except BagOpenError:
        raise
    except _READER_FAILURES as err:
        mcaps = sorted(resolved.glob("*.mcap")) if resolved.is_dir() else []
        if len(mcaps) != 1:
            raise BagOpenError(f"cannot open bag {str(path)!r}: {_describe(err)}") from err
        # An MCAP whose summary/footer is damaged (a truncated recording): scan it instead.
        try:
            reader = McapSalvageReader(mcaps[0])
        except Exception as err2:
            raise BagOpenError(f"cannot open bag {str(path)!r}: {_describe(err)}") from err2
        reader.index_error = _describe(err)
    try:
        yield reader
    finally:
        fp = getattr(reader, "_pipeline_servo_fast", None)
        if fp is not None:
            fp.close()
        with contextlib.suppress(Exception):
            reader.close()


def _describe(err: BaseException) -> str:
    text = str(err).strip() or type(err).__name__
    return f"{type(err).__name__}: {text}" if not isinstance(err, BagError) else text


def iter_messages(
    reader: AnyReader, connections: Sequence[Connection]
) -> Iterator[tuple[Connection, int, bytes]]:
    """Yield ``(connection, log_ns, rawdata)`` in time order; reader failures → BagReadError.

    Only failures of the reader itself are converted (a truncated MCAP chunk, a corrupt
    database page); the consumer's own exceptions pass through untouched. A complete rosbag2
    MCAP bag is read through :class:`McapFastPath` (same messages, same order, no copies: the
    data are then ``memoryview`` slices valid until the next item).
    """
    gen = _fast_messages(reader, connections) or reader.messages(connections=list(connections))
    while True:
        try:
            item = next(gen)
        except StopIteration:
            return
        except _READER_FAILURES as err:
            raise BagReadError(f"the bag is truncated or corrupt: {_describe(err)}") from err
        yield item


def _fast_messages(
    reader: Any, connections: Sequence[Any]
) -> Iterator[tuple[Any, int, memoryview]] | None:
    fp = _fast_path_for(reader)
    if fp is None:
        return None
    by_key = {(c.topic, c.msgtype): c for c in connections}
    wanted: dict[int, Any] = {}
    for cid, (topic, msgtype) in fp.channels.items():
        conn = by_key.get((topic, msgtype))
        if conn is not None:
            wanted[cid] = conn
    if len(set(map(id, wanted.values()))) != len(by_key):
        return None  # a connection without its channel: let rosbags handle it

    def gen() -> Iterator[tuple[Any, int, memoryview]]:
        for cid, log_ns, data in fp.messages(set(wanted)):
            yield wanted[cid], log_ns, data

    return gen()


_JAZZY_DIGESTS: dict[str, str | None] = {}


def _jazzy_digest(msgtype: str) -> str | None:
    if msgtype not in _JAZZY_DIGESTS:
        try:
            _JAZZY_DIGESTS[msgtype] = TYPESTORE.hash_rihs01(msgtype)
        except Exception:  # not a Jazzy type
            _JAZZY_DIGESTS[msgtype] = None
    return _JAZZY_DIGESTS[msgtype]


def deserialize(reader: Any, conn: Any, rawdata: bytes | memoryview) -> Any:
    """Deserialize a message of ``conn`` read from ``reader``.

    ROS 2 messages whose definition hash (RIHS01) equals Jazzy's are decoded by the
    process-wide Jazzy typestore, whose generated code is compiled once per process (the
    reader's own typestore compiles it again for every bag opened); anything else goes through
    ``reader.deserialize``. Raises ``AnyReaderError`` on bytes that do not decode.
    """
    digest = getattr(conn, "digest", "")
    if digest and getattr(reader, "is2", False) and digest == _jazzy_digest(conn.msgtype):
        try:
            return TYPESTORE.deserialize_cdr(rawdata, conn.msgtype)
        except Exception as err:
            raise AnyReaderError(f"cannot deserialize {conn.msgtype}: {err}") from err
    return reader.deserialize(rawdata, conn.msgtype)


# --------------------------------------------------------------------------------------------
# Topics


@dataclass(frozen=True)
class ImageTopic:
    """An image topic of a bag."""

    name: str
    msgtype: str
    count: int

    @property
    def compressed(self) -> bool:
        """Whether the topic carries sensor_msgs/CompressedImage."""
        return self.msgtype == COMPRESSED_IMAGE_TYPE


def image_topics(reader: AnyReader) -> list[ImageTopic]:
    """All Image / CompressedImage topics of the bag, sorted by name."""
    return [
        ImageTopic(name, info.msgtype, int(info.msgcount))
        for name, info in sorted(reader.topics.items())
        if info.msgtype in IMAGE_TYPES
    ]


def select_image_topic(reader: AnyReader, topic: str | None = None) -> ImageTopic:
    """The camera topic to process: ``topic`` if given, else the only image topic of the bag.

    Raises :class:`TopicSelectionError` when there is none, when several exist and none was
    chosen, or when ``topic`` is missing or not an image topic.
    """
    found = image_topics(reader)
    if topic is not None:
        info = reader.topics.get(topic)
        if info is None:
            names = ", ".join(t.name for t in found) or "none"
            raise TopicSelectionError(f"topic {topic!r} is not in the bag (image topics: {names})")
        if info.msgtype not in IMAGE_TYPES:
            raise TopicSelectionError(
                f"topic {topic!r} is {info.msgtype}, not sensor_msgs/Image or CompressedImage"
            )
        return ImageTopic(topic, info.msgtype, int(info.msgcount))
    if not found:
        listing = ", ".join(f"{n} ({i.msgtype})" for n, i in sorted(reader.topics.items()))
        raise TopicSelectionError(
            "no sensor_msgs/Image or sensor_msgs/CompressedImage topic in the bag"
            + (f"; it holds {listing}" if listing else "; it holds no topics")
        )
    if len(found) > 1:
        names = ", ".join(t.name for t in found)
        raise TopicSelectionError(f"several image topics ({names}); choose one with --topic")
    return found[0]


def camera_info_topic_for(reader: AnyReader, image_topic: str) -> str | None:
    """The CameraInfo topic that belongs to ``image_topic``, or None.

    Preference: ``<ns>/camera_info`` for an image topic ``<ns>/<name>`` (or
    ``<ns>/<name>/compressed``); else the only CameraInfo topic of the bag.
    """
    infos = sorted(n for n, i in reader.topics.items() if i.msgtype == CAMERA_INFO_TYPE)
    base = image_topic
    if base.endswith("/compressed"):
        base = base[: -len("/compressed")]
    ns = base.rsplit("/", 1)[0]
    wanted = f"{ns}/camera_info"
    if wanted in infos:
        return wanted
    return infos[0] if len(infos) == 1 else None


def connections_of(reader: AnyReader, topic: str) -> list[Connection]:
    """The connections of ``topic`` (empty when absent)."""
    return [c for c in reader.connections if c.topic == topic]


# --------------------------------------------------------------------------------------------
# Camera intrinsics


@dataclass(frozen=True)
class CameraIntrinsics:
    """Intrinsics of a ROS camera (sensor_msgs/CameraInfo or a camera_calibration YAML).

    Attributes:
        width, height: image size [px].
        K: the 3×3 camera matrix, row-major (9,) [px].
        D: distortion coefficients as given (plumb_bob: k1, k2, p1, p2, k3).
        distortion_model: ``plumb_bob`` (also accepted: ``rational_polynomial`` whose k4..k6
            vanish, and an empty model with no or zero coefficients).
    """

    width: int
    height: int
    K: tuple[float, ...]
    D: tuple[float, ...] = ()
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise IntrinsicsError(f"image size must be positive, got {self.width}×{self.height}")
        if len(self.K) != 9 or not all(math.isfinite(x) for x in self.K):
            raise IntrinsicsError(f"camera matrix K must have 9 finite numbers, got {self.K}")
        fx, fy, k22 = self.K[0], self.K[4], self.K[8]
        if fx <= 0.0 or fy <= 0.0 or k22 == 0.0:
            raise IntrinsicsError(
                f"camera matrix K is not calibrated (fx={fx}, fy={fy}, K[2,2]={k22})"
            )
        if not all(math.isfinite(x) for x in self.D):
            raise IntrinsicsError(f"distortion coefficients must be finite, got {self.D}")
        self.plumb_bob()  # validates the model

    @property
    def fx(self) -> float:
        """Focal length along x [px]."""
        return self.K[0] / self.K[8]

    @property
    def fy(self) -> float:
        """Focal length along y [px]."""
        return self.K[4] / self.K[8]

    @property
    def cx(self) -> float:
        """Principal point x [px]."""
        return self.K[2] / self.K[8]

    @property
    def cy(self) -> float:
        """Principal point y [px]."""
        return self.K[5] / self.K[8]

    def plumb_bob(self) -> tuple[float, float, float, float, float]:
        """The distortion as plumb_bob ``(k1, k2, p1, p2, k3)``; IntrinsicsError if impossible."""
        model = self.distortion_model.strip().lower()
        d = [float(x) for x in self.D]
        if model in ("", "none") and not any(d):
            return (0.0, 0.0, 0.0, 0.0, 0.0)
        if model == "plumb_bob" and len(d) <= 5:
            return tuple((d + [0.0] * 5)[:5])  # type: ignore[return-value]
        if model == "rational_polynomial" and len(d) <= 8 and not any(d[5:]):
            return tuple((d + [0.0] * 5)[:5])  # type: ignore[return-value]
        raise IntrinsicsError(
            f"distortion model {self.distortion_model!r} with {len(d)} coefficients is not "
            "supported (plumb_bob k1, k2, p1, p2, k3 is)"
        )


def intrinsics_from_msg(msg: Any) -> CameraIntrinsics:
    """:class:`CameraIntrinsics` of a deserialized sensor_msgs/CameraInfo (ROS 1 or ROS 2).

    Raises :class:`IntrinsicsError` on an uncalibrated (all-zero K) or malformed message.
    """
    # ROS 1 spells the fields in capitals (K, D), ROS 2 in lower case (k, d).
    k = getattr(msg, "k", None)
    if k is None:
        k = msg.K
    d = getattr(msg, "d", None)
    if d is None:
        d = msg.D
    return CameraIntrinsics(
        width=int(msg.width),
        height=int(msg.height),
        K=tuple(float(x) for x in np.asarray(k).reshape(-1)),
        D=tuple(float(x) for x in np.asarray(d).reshape(-1)),
        distortion_model=str(msg.distortion_model),
    )


def load_camera_info_yaml(path: str | Path) -> CameraIntrinsics:
    """Read a camera_calibration YAML file (as written by ``camera_calibration``).

    Keys: ``image_width``, ``image_height``, ``camera_matrix: {rows: 3, cols: 3, data: [9]}``,
    ``distortion_model``, ``distortion_coefficients: {rows, cols, data}``.
    """
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf8"))
    except OSError as err:
        raise IntrinsicsError(f"cannot read camera info file {str(p)!r}: {err}") from err
    except yaml.YAMLError as err:
        raise IntrinsicsError(f"camera info file {str(p)!r} is not valid YAML: {err}") from err
    if not isinstance(doc, Mapping):
        raise IntrinsicsError(f"camera info file {str(p)!r} does not hold a YAML mapping")

    def matrix(key: str, size: int | None) -> tuple[float, ...]:
        node = doc.get(key)
        if node is None:
            if size is None:
                return ()
            raise IntrinsicsError(f"camera info file {str(p)!r} has no {key!r}")
        data = node.get("data") if isinstance(node, Mapping) else node
        try:
            values = tuple(float(x) for x in data)
        except (TypeError, ValueError) as err:
            raise IntrinsicsError(f"{key!r} in {str(p)!r} must be a list of numbers") from err
        if size is not None and len(values) != size:
            raise IntrinsicsError(f"{key!r} in {str(p)!r} must have {size} numbers")
        if isinstance(node, Mapping) and "rows" in node and "cols" in node:
            if int(node["rows"]) * int(node["cols"]) != len(values):
                raise IntrinsicsError(f"{key!r} in {str(p)!r}: rows × cols ≠ len(data)")
        return values

    try:
        width = int(doc["image_width"])
        height = int(doc["image_height"])
    except (KeyError, TypeError, ValueError) as err:
        raise IntrinsicsError(
            f"camera info file {str(p)!r} needs integer image_width and image_height"
        ) from err
    return CameraIntrinsics(
        width=width,
        height=height,
        K=matrix("camera_matrix", 9),
        D=matrix("distortion_coefficients", None),
        distortion_model=str(doc.get("distortion_model", "plumb_bob")),
    )


def camera_info_yaml_text(intr: CameraIntrinsics, camera_name: str = "camera") -> str:
    """The camera_calibration YAML of ``intr`` (inverse of :func:`load_camera_info_yaml`)."""
    K = list(intr.K)
    P = [K[0], K[1], K[2], 0.0, K[3], K[4], K[5], 0.0, K[6], K[7], K[8], 0.0]
    doc = {
        "image_width": intr.width,
        "image_height": intr.height,
        "camera_name": camera_name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": K},
        "distortion_model": intr.distortion_model,
        "distortion_coefficients": {"rows": 1, "cols": len(intr.D), "data": list(intr.D)},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": P},
    }
    return yaml.safe_dump(doc, sort_keys=False)


def first_camera_info(reader: AnyReader, topic: str) -> CameraIntrinsics | None:
    """The intrinsics of the first valid CameraInfo message on ``topic`` (None if none is)."""
    for conn, _, raw in iter_messages(reader, connections_of(reader, topic)):
        try:
            return intrinsics_from_msg(deserialize(reader, conn, raw))
        except (IntrinsicsError, AnyReaderError):
            continue
    return None


# --------------------------------------------------------------------------------------------
# Node parameter files


def load_node_params(path: str | Path, node: str = "line_detector") -> dict[str, Any]:
    """The ``ros__parameters`` of ``node`` in a ROS 2 parameter YAML file.

    Sections matched, later ones overriding earlier ones: ``/**``, ``**``, ``node``, ``/node``
    (and ``/<ns>/node``). Raises :class:`ParamsFileError` when the file cannot be read or has no
    such section.
    """
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf8"))
    except OSError as err:
        raise ParamsFileError(f"cannot read parameter file {str(p)!r}: {err}") from err
    except yaml.YAMLError as err:
        raise ParamsFileError(f"parameter file {str(p)!r} is not valid YAML: {err}") from err
    if not isinstance(doc, Mapping):
        raise ParamsFileError(f"parameter file {str(p)!r} does not hold a YAML mapping")
    merged: dict[str, Any] = {}
    found = False
    keys = [k for k in doc if str(k) in ("/**", "**")]
    keys += [k for k in doc if str(k).strip("/").split("/")[-1] == node]
    for key in keys:
        section = doc[key]
        if isinstance(section, Mapping) and isinstance(section.get("ros__parameters"), Mapping):
            merged.update(_flatten(section["ros__parameters"]))
            found = True
    if not found:
        names = ", ".join(str(k) for k in doc) or "none"
        raise ParamsFileError(
            f"parameter file {str(p)!r} has no '{node}: ros__parameters:' section (has: {names})"
        )
    return merged


def _flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested parameter mappings → dotted names, as ROS 2 declares them."""
    out: dict[str, Any] = {}
    for k, v in mapping.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{name}."))
        else:
            out[name] = v
    return out


# --------------------------------------------------------------------------------------------
# Messages ↔ numpy


def stamp_ns(header: Any) -> int:
    """Header stamp [ns] of a ROS 1 (``secs``/``nsecs``) or ROS 2 (``sec``/``nanosec``) header."""
    st = header.stamp
    sec = getattr(st, "sec", None)
    if sec is None:
        return int(st.secs) * 1_000_000_000 + int(st.nsecs)
    return int(sec) * 1_000_000_000 + int(st.nanosec)


def make_header(stamp: int, frame_id: str = "") -> Any:
    """A Jazzy std_msgs/Header with ``stamp`` [ns] and ``frame_id``."""
    types = TYPESTORE.types
    sec, nanosec = divmod(int(stamp), 1_000_000_000)
    return types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def jazzy_header(header: Any) -> Any:
    """The same stamp and frame_id as ``header`` (ROS 1 or 2) as a Jazzy std_msgs/Header."""
    return make_header(stamp_ns(header), str(header.frame_id))


def image_from_msg(msg: Any, msgtype: str) -> NDArray[np.uint8]:
    """Decode a deserialized Image / CompressedImage into a BGR (H, W, 3) or mono (H, W) array.

    Raises :class:`FrameDecodeError` when the message cannot be decoded (unknown encoding, wrong
    data length, corrupt JPEG...).
    """
    from pipeline_servo.vision.image_codec import (
        ImageFormatError,
        decode_compressed,
        decode_image,
    )

    try:
        if msgtype == COMPRESSED_IMAGE_TYPE:
            return decode_compressed(str(msg.format), _as_bytes(msg.data))
        if msgtype == IMAGE_TYPE:
            return decode_image(
                str(msg.encoding),
                int(msg.height),
                int(msg.width),
                int(msg.step),
                _as_bytes(msg.data),
                int(msg.is_bigendian),
            )
    except (ImageFormatError, ValueError) as err:
        raise FrameDecodeError(str(err)) from err
    raise FrameDecodeError(f"{msgtype} is not an image type")


def _as_bytes(data: Any) -> bytes | memoryview:
    if isinstance(data, np.ndarray):
        return memoryview(np.ascontiguousarray(data, dtype=np.uint8)).cast("B")
    return bytes(data)


def polygon_stamped(header: Any, borders: BorderPoints | None) -> Any:
    """geometry_msgs/PolygonStamped of the contract: 4 points (border 1, border 2) or empty."""
    types = TYPESTORE.types
    point = types["geometry_msgs/msg/Point32"]
    points = []
    if borders is not None:
        b = np.asarray(borders, dtype=float).reshape(4, 3)
        points = [point(x=float(x), y=float(y), z=float(z)) for x, y, z in b]
    return types["geometry_msgs/msg/PolygonStamped"](
        header=header, polygon=types["geometry_msgs/msg/Polygon"](points=points)
    )


def borders_from_polygon(msg: Any) -> BorderPoints | None:
    """The (2, 2, 3) borders of a PolygonStamped of the contract; None for an empty polygon.

    The contract's checks are those of
    :func:`~pipeline_servo.control.features.border_points_from_xyz`, whose
    :class:`~pipeline_servo.control.features.FeatureError` (a ``ValueError``) a bad polygon raises.
    """
    return border_points_from_xyz([(p.x, p.y, p.z) for p in msg.polygon.points])


def image_msg(header: Any, image: NDArray[np.uint8]) -> Any:
    """sensor_msgs/Image (``bgr8`` for (H, W, 3), ``mono8`` for (H, W)) holding ``image``."""
    arr = np.ascontiguousarray(image, dtype=np.uint8)
    if arr.ndim == 3 and arr.shape[2] == 3:
        encoding, channels = "bgr8", 3
    elif arr.ndim == 2:
        encoding, channels = "mono8", 1
    else:
        raise ValueError(f"image must be (H, W) or (H, W, 3) uint8, got shape {arr.shape}")
    h, w = arr.shape[:2]
    return TYPESTORE.types[IMAGE_TYPE](
        header=header,
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * channels,
        data=arr.reshape(-1),
    )


def compressed_image_msg(header: Any, fmt: str, data: bytes) -> Any:
    """sensor_msgs/CompressedImage with the given ROS ``format`` string and encoded bytes."""
    return TYPESTORE.types[COMPRESSED_IMAGE_TYPE](
        header=header, format=fmt, data=np.frombuffer(data, dtype=np.uint8)
    )


def camera_info_msg(header: Any, intr: CameraIntrinsics) -> Any:
    """sensor_msgs/CameraInfo of ``intr`` (R = I, P = [K | 0])."""
    types = TYPESTORE.types
    K = np.asarray(intr.K, dtype=float)
    P = np.zeros(12)
    P[[0, 1, 2, 4, 5, 6, 8, 9, 10]] = K
    return types[CAMERA_INFO_TYPE](
        header=header,
        height=intr.height,
        width=intr.width,
        distortion_model=intr.distortion_model,
        d=np.asarray(intr.D, dtype=float),
        k=K,
        r=np.eye(3).reshape(-1),
        p=P,
        binning_x=0,
        binning_y=0,
        roi=types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def vector3(msg: Any) -> NDArray[np.float64]:
    """(3,) array of a geometry_msgs/Vector3 or Point."""
    return np.array([msg.x, msg.y, msg.z], dtype=float)


def quaternion_xyzw(msg: Any) -> NDArray[np.float64]:
    """(4,) array ``(x, y, z, w)`` of a geometry_msgs/Quaternion."""
    return np.array([msg.x, msg.y, msg.z, msg.w], dtype=float)


def serialize(msg: Any, msgtype: str) -> memoryview:
    """CDR bytes of ``msg`` with the Jazzy definitions."""
    return TYPESTORE.serialize_cdr(msg, msgtype)


# --------------------------------------------------------------------------------------------
# Writing


def parse_storage(name: str) -> StoragePlugin:
    """``"mcap"`` or ``"sqlite3"`` → the rosbags storage plugin."""
    try:
        return {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[name]
    except KeyError:
        raise ValueError(f"storage must be 'mcap' or 'sqlite3', got {name!r}") from None


def prepare_output(path: str | Path, force: bool) -> Path:
    """Check that ``path`` may be written; with ``force`` remove an existing bag there.

    Without ``force`` an existing path raises :class:`OutputExistsError`. With ``force`` only a
    rosbag2 directory (``metadata.yaml`` or storage files only) or a plain file is removed;
    any other directory raises :class:`OutputExistsError` rather than being deleted.
    """
    p = Path(path)
    if not p.exists() and not p.is_symlink():
        return p
    if not force:
        raise OutputExistsError(f"output {str(p)!r} exists; pass --force to overwrite it")
    if p.is_dir() and not p.is_symlink():
        entries = list(p.iterdir())
        looks_like_bag = (p / "metadata.yaml").exists() or all(
            e.is_file() and (e.suffix in STORAGE_SUFFIXES or e.name.endswith(("-shm", "-wal")))
            for e in entries
        )
        if not looks_like_bag:
            raise OutputExistsError(
                f"output {str(p)!r} is a directory that is not a bag; not removing it"
            )
        shutil.rmtree(p)
    else:
        p.unlink()
    return p


@dataclass
class BagWriter:
    """A rosbag2 writer for Jazzy messages that is always closed into a readable bag.

    Use as a context manager; :meth:`close` is idempotent and also runs when the body raises,
    so the bag holds (and its metadata lists) everything written so far.
    """

    path: Path
    storage: str = "mcap"
    compress: bool = False
    """zstd chunk compression (MCAP only; read natively by ros2 bag and Foxglove)."""
    _writer: Writer | None = field(default=None, init=False, repr=False)
    _connections: dict[str, Connection] = field(default_factory=dict, init=False, repr=False)
    counts: dict[str, int] = field(default_factory=dict, init=False)

    def open(self) -> BagWriter:
        """Create the bag directory; raises :class:`BagError` if that is impossible."""
        try:
            plugin = parse_storage(self.storage)
            w = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=plugin)
            if self.compress and plugin == StoragePlugin.MCAP:
                w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            w.open()
        except Exception as err:
            raise BagError(f"cannot create output bag {str(self.path)!r}: {err}") from err
        self._writer = w
        return self

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register ``topic`` with the Jazzy definition of ``msgtype`` (idempotent)."""
        if self._writer is None:
            raise BagError("output bag is not open")
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=TYPESTORE
            )
            self.counts[topic] = 0

    def write(self, topic: str, log_ns: int, msg: Any) -> None:
        """Serialize ``msg`` (a Jazzy message object) and write it at bag time ``log_ns``."""
        if self._writer is None:
            raise BagError("output bag is not open")
        conn = self._connections[topic]
        self._writer.write(conn, int(log_ns), serialize(msg, conn.msgtype))
        self.counts[topic] += 1

    def write_raw(self, topic: str, log_ns: int, data: bytes | memoryview) -> None:
        """Write already serialized CDR bytes."""
        if self._writer is None:
            raise BagError("output bag is not open")
        self._writer.write(self._connections[topic], int(log_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Write the index and metadata.yaml (no-op when already closed)."""
        w, self._writer = self._writer, None
        if w is not None:
            w.close()

    def __enter__(self) -> BagWriter:
        return self.open() if self._writer is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_topic(
    path: str | Path, topics: Iterable[str]
) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_ns, message)`` of the given topics of a bag, in time order."""
    wanted = set(topics)
    with open_bag(path) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, log_ns, raw in iter_messages(reader, conns):
            yield conn.topic, log_ns, deserialize(reader, conn, raw)


# --------------------------------------------------------------------------------------------
# Navigation messages (sample bags, run records)


def _diag(var: float, n: int = 3) -> NDArray[np.float64]:
    return np.eye(n).reshape(-1) * float(var)


def vector3_msg(v: Any) -> Any:
    """geometry_msgs/Vector3 of a 3-vector."""
    x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
    return TYPESTORE.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def imu_msg(
    header: Any, quat_xyzw: Any, Omega: Any, orientation_var: float = 0.0, gyro_var: float = 0.0
) -> Any:
    """sensor_msgs/Imu: orientation of B w.r.t. NED, Ω in B; no linear acceleration (REP 145).

    The linear-acceleration covariance starts with −1 ("not provided").
    """
    types = TYPESTORE.types
    qx, qy, qz, qw = (float(c) for c in np.asarray(quat_xyzw, dtype=float).reshape(4))
    acc_cov = np.zeros(9)
    acc_cov[0] = -1.0
    return types["sensor_msgs/msg/Imu"](
        header=header,
        orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        orientation_covariance=_diag(orientation_var),
        angular_velocity=vector3_msg(Omega),
        angular_velocity_covariance=_diag(gyro_var),
        linear_acceleration=vector3_msg((0.0, 0.0, 0.0)),
        linear_acceleration_covariance=acc_cov,
    )


def dvl_twist_msg(header: Any, V: Any, var: float = 0.0) -> Any:
    """geometry_msgs/TwistWithCovarianceStamped of the DVL: linear = V in B, angular unknown."""
    types = TYPESTORE.types
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = cov[2, 2] = float(var)
    cov[3, 3] = cov[4, 4] = cov[5, 5] = -1.0
    twist = types["geometry_msgs/msg/Twist"](linear=vector3_msg(V), angular=vector3_msg((0, 0, 0)))
    return types["geometry_msgs/msg/TwistWithCovarianceStamped"](
        header=header,
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist, covariance=cov.reshape(-1)
        ),
    )


def odometry_msg(
    header: Any, child_frame_id: str, p: Any, quat_xyzw: Any, V: Any, Omega: Any
) -> Any:
    """nav_msgs/Odometry of the ground truth: pose of B in NED, twist (V, Ω) in B."""
    types = TYPESTORE.types
    px, py, pz = (float(c) for c in np.asarray(p, dtype=float).reshape(3))
    qx, qy, qz, qw = (float(c) for c in np.asarray(quat_xyzw, dtype=float).reshape(4))
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=px, y=py, z=pz),
        orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    twist = types["geometry_msgs/msg/Twist"](linear=vector3_msg(V), angular=vector3_msg(Omega))
    return types["nav_msgs/msg/Odometry"](
        header=header,
        child_frame_id=child_frame_id,
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


# --------------------------------------------------------------------------------------------
# Salvage reading of MCAP files (no summary, no metadata.yaml, truncated)

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class SalvageTopic:
    """Inventory entry of a scanned MCAP file (the fields replay needs of rosbags' TopicInfo)."""

    msgtype: str
    msgcount: int


@dataclass(frozen=True)
class SalvageConnection:
    """A channel of a scanned MCAP file (``topic``/``msgtype`` as a rosbags Connection)."""

    id: int
    topic: str
    msgtype: str


class McapSalvageReader:
    """Sequential reader of one MCAP file that needs neither its summary nor ``metadata.yaml``.

    It reads records from the start (Schema, Channel, Message, Chunk with zstd/lz4/none
    compression) and stops cleanly at the first incomplete or corrupt record; ``broken`` then
    says where and why. Used for a recording whose writer died (no footer, no metadata) and for
    stand-alone ``.mcap`` files. Messages come in file order (a recorder writes them in time
    order). It offers the subset of the ``AnyReader`` interface that this package uses.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.broken: str | None = None
        self.index_error: str | None = None
        self._schemas: dict[int, tuple[str, str, str]] = {}
        self._channels: dict[int, SalvageConnection] = {}
        self._counts: dict[int, int] = {}
        self._t_min = self._t_max = 0
        self.typestore = TYPESTORE
        with self.path.open("rb") as fh:
            if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise BagOpenError(f"{str(self.path)!r} is not an MCAP file (bad magic)")
        first = True
        for cid, log_ns, _ in self._scan(want_data=False):
            self._counts[cid] = self._counts.get(cid, 0) + 1
            self._t_min = log_ns if first else min(self._t_min, log_ns)
            self._t_max = max(self._t_max, log_ns)
            first = False
        self.typestore = self._build_typestore()
        self.connections = [self._channels[i] for i in sorted(self._channels)]
        self.topics = {
            c.topic: SalvageTopic(c.msgtype, self._counts.get(c.id, 0)) for c in self.connections
        }

    @property
    def duration(self) -> int:
        """Span [ns] between the first and the last message read."""
        return self._t_max - self._t_min

    def _build_typestore(self) -> Any:
        from rosbags.typesys import get_types_from_msg

        typs: dict[str, Any] = {}
        for name, encoding, data in self._schemas.values():
            if encoding == "ros2msg" and data.strip():
                try:
                    typs.update(get_types_from_msg(data, name))
                except Exception:  # an unparsable schema: fall back to Jazzy's definition
                    continue
        if not typs:
            return TYPESTORE
        store = get_typestore(Stores.ROS2_JAZZY)
        store.register(typs)
        return store

    def deserialize(self, rawdata: bytes | memoryview, msgtype: str) -> Any:
        """Deserialize CDR bytes with the file's schemas (Jazzy's where it has none)."""
        try:
            return self.typestore.deserialize_cdr(rawdata, msgtype)
        except Exception as err:
            raise AnyReaderError(f"cannot deserialize {msgtype}: {err}") from err

    def messages(
        self, connections: Iterable[Any] = ()
    ) -> Iterator[tuple[SalvageConnection, int, bytes]]:
        """Yield ``(connection, log_ns, data)`` for the given connections (all when empty)."""
        wanted = {c.id for c in connections}
        for cid, log_ns, data in self._scan(want_data=True):
            if not wanted or cid in wanted:
                yield self._channels[cid], log_ns, data

    def close(self) -> None:
        """Nothing to release (files are opened per scan)."""

    # -- record scanning
    def _scan(self, want_data: bool) -> Iterator[tuple[int, int, bytes]]:
        with self.path.open("rb") as fh:
            fh.seek(len(MCAP_MAGIC))
            try:
                yield from self._records(fh, want_data, nested=False)
            except _TruncatedError as t:
                self.broken = str(t)

    def _records(self, fh: Any, want_data: bool, nested: bool) -> Iterator[tuple[int, int, bytes]]:
        import io

        while True:
            head = fh.read(9)
            if not head:
                return
            if len(head) < 9:
                raise _TruncatedError(f"incomplete record header at byte {fh.tell() - len(head)}")
            op = head[0]
            (length,) = struct.unpack_from("<Q", head, 1)
            start = fh.tell()
            body = fh.read(length) if op in (0x03, 0x04, 0x05, 0x06) else None
            if body is None:
                fh.seek(length, 1)
                if fh.tell() - start != length or (not nested and _past_end(fh)):
                    raise _TruncatedError(
                        f"incomplete record (opcode 0x{op:02x}) at byte {start - 9}"
                    )
                if op == 0x02 and not nested:  # footer: done
                    return
                continue
            if len(body) != length:
                raise _TruncatedError(f"incomplete record (opcode 0x{op:02x}) at byte {start - 9}")
            try:
                if op == 0x03:
                    sid, = struct.unpack_from("<H", body, 0)
                    name, o = _mcap_str(body, 2)
                    enc, o = _mcap_str(body, o)
                    (n,) = struct.unpack_from("<I", body, o)
                    data = body[o + 4: o + 4 + n].decode("utf8")
                    self._schemas[sid] = (name, enc, data)
                elif op == 0x04:
                    cid, sid = struct.unpack_from("<HH", body, 0)
                    topic, _ = _mcap_str(body, 4)
                    msgtype = self._schemas.get(sid, ("", "", ""))[0]
                    self._channels.setdefault(cid, SalvageConnection(cid, topic, msgtype))
                elif op == 0x05:
                    cid, _seq, log_ns = struct.unpack_from("<HIQ", body, 0)
                    if cid not in self._channels:
                        raise ValueError(f"message on unknown channel {cid}")
                    yield cid, log_ns, (body[22:] if want_data else b"")
                elif op == 0x06:
                    _, _, usize, _crc = struct.unpack_from("<QQQI", body, 0)
                    comp, o = _mcap_str(body, 28)
                    (csize,) = struct.unpack_from("<Q", body, o)
                    payload = body[o + 8: o + 8 + csize]
                    raw = _mcap_decompress(comp, payload, usize)
                    yield from self._records(io.BytesIO(raw), want_data, nested=True)
            except _TruncatedError:
                raise
            except Exception as err:
                raise _TruncatedError(f"corrupt record (opcode 0x{op:02x}) at byte {start - 9}: "
                                 f"{err}") from err


class _TruncatedError(Exception):
    """Internal: the scan met the end of the usable data."""


def _past_end(fh: Any) -> bool:
    pos = fh.tell()
    end = fh.seek(0, 2)
    fh.seek(pos)
    return pos > end


def _mcap_str(buf: bytes, offset: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, offset)
    end = offset + 4 + n
    if end > len(buf):
        raise ValueError("string runs past its record")
    return bytes(buf[offset + 4: end]).decode("utf8"), end


def _mcap_decompress(compression: str, payload: bytes, size: int) -> bytes:
    if compression == "":
        return payload
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            from backports import zstd  # type: ignore[no-redef]
        return zstd.decompress(payload)
    if compression == "lz4":
        from lz4.frame import decompress  # type: ignore[import-untyped]

        return decompress(payload)
    raise ValueError(f"unsupported chunk compression {compression!r}")


# --------------------------------------------------------------------------------------------
# Zero-copy iteration over indexed MCAP files


class McapFastPath:
    """Zero-copy iteration over the chunks of a complete MCAP file (memory-mapped).

    rosbags copies every message about three times on its way out of an MCAP chunk; for raw
    640×480 images that is most of the bag-side cost. This iterator yields ``memoryview``
    slices of the mapped file (of the decompressed chunk for zstd/lz4 chunks) in the **same
    order as rosbags**: chunks in file order, each chunk's messages sorted by log time
    (stable). :meth:`plan` accepts a file only when that order is the time order, i.e. the
    chunks' time ranges do not overlap and every message sits in a chunk; otherwise the caller
    keeps the rosbags reader. Views are only valid until the next item (consumers copy).
    """

    def __init__(self, path: Path) -> None:
        import mmap

        self.path = path
        self._fh = path.open("rb")
        try:
            self._mm = mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError):
            self._fh.close()
            raise
        self._view = memoryview(self._mm)
        self.chunks: list[tuple[int, int, str, int, int]] = []  # payload off, size, comp, t0, t1
        self.channels: dict[int, tuple[str, str]] = {}  # id → (topic, schema name)

    @classmethod
    def plan(cls, path: Path) -> McapFastPath | None:
        """The fast path for ``path``, or None when the file does not qualify (or on doubt)."""
        try:
            fp = cls(path)
        except (OSError, ValueError):
            return None
        try:
            ok = fp._scan_top_level()
        except Exception:
            ok = False
        if not ok:
            fp.close()
            return None
        return fp

    def _scan_top_level(self) -> bool:
        v, end = self._view, len(self._view)
        if bytes(v[:8]) != MCAP_MAGIC:
            return False
        schemas: dict[int, str] = {}
        off, last_t1, footer = 8, None, False
        while off + 9 <= end:
            op = v[off]
            (length,) = struct.unpack_from("<Q", v, off + 1)
            body = off + 9
            if body + length > end:
                return False
            if op == 0x05:  # a message outside any chunk: leave it to rosbags
                return False
            if op == 0x03:
                (sid,) = struct.unpack_from("<H", v, body)
                schemas[sid], _ = _mcap_str(v, body + 2)
            elif op == 0x04:
                cid, sid = struct.unpack_from("<HH", v, body)
                topic, _ = _mcap_str(v, body + 4)
                self.channels[cid] = (topic, schemas.get(sid, ""))
            elif op == 0x06:
                t0, t1, usize, _crc = struct.unpack_from("<QQQI", v, body)
                comp, o = _mcap_str(v, body + 28)
                (csize,) = struct.unpack_from("<Q", v, o)
                if last_t1 is not None and t0 < last_t1:
                    return False  # overlapping chunks: the file order is not the time order
                last_t1 = t1
                self.chunks.append((o + 8, csize, comp, usize, t0))
            elif op == 0x02:
                footer = True
                break
            off = body + length
        return footer and bool(self.channels) and all(c[2] in ("", "zstd", "lz4")
                                                      for c in self.chunks)

    def messages(self, channel_ids: set[int]) -> Iterator[tuple[int, int, memoryview]]:
        """Yield ``(channel_id, log_ns, data)`` of the given channels in rosbags' order."""
        for payload, csize, comp, usize, _ in self.chunks:
            raw = self._view[payload: payload + csize]
            buf = raw if comp == "" else memoryview(_mcap_decompress(comp, raw, usize))
            found: list[tuple[int, int, memoryview]] = []
            off, end = 0, len(buf)
            while off + 9 <= end:
                op = buf[off]
                (length,) = struct.unpack_from("<Q", buf, off + 1)
                body = off + 9
                if body + length > end:
                    raise ValueError("chunk record runs past its chunk")
                if op == 0x05:
                    cid, _seq, log_ns = struct.unpack_from("<HIQ", buf, body)
                    if cid in channel_ids:
                        found.append((log_ns, cid, buf[body + 22: body + length]))
                off = body + length
            found.sort(key=lambda m: m[0])
            for log_ns, cid, data in found:
                yield cid, log_ns, data
            del found, buf, raw
            self._drop_pages(payload, csize)

    def _drop_pages(self, offset: int, size: int) -> None:
        """Drop the pages of a finished chunk from the resident set (madvise DONTNEED).

        They are clean file pages; the kernel re-reads them if they are ever touched again. So
        the resident memory does not grow with the bag length.
        """
        import mmap

        if not hasattr(self._mm, "madvise") or not hasattr(mmap, "MADV_DONTNEED"):
            return
        start = offset - offset % mmap.PAGESIZE
        with contextlib.suppress(OSError, ValueError):
            self._mm.madvise(mmap.MADV_DONTNEED, start, offset + size - start)

    def close(self) -> None:
        """Unmap (left to the garbage collector if a view is still alive)."""
        try:
            self._view.release()
            self._mm.close()
        except BufferError:
            pass
        self._fh.close()


def _fast_path_for(reader: Any) -> McapFastPath | None:
    """The zero-copy path of an opened rosbag2 MCAP bag (cached on the reader), or None."""
    if not isinstance(reader, AnyReader) or not getattr(reader, "is2", False):
        return None
    cached = getattr(reader, "_pipeline_servo_fast", False)
    if cached is not False:
        return cached
    fp = None
    paths = list(getattr(reader, "paths", []))
    if len(paths) == 1:
        mcaps = sorted(Path(paths[0]).glob("*.mcap"))
        if len(mcaps) == 1 and not list(Path(paths[0]).glob("*.mcap.zstd")):
            fp = McapFastPath.plan(mcaps[0])
    reader._pipeline_servo_fast = fp  # type: ignore[attr-defined]
    return fp
