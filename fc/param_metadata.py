"""Parameter metadata for ground stations: PX4's ``parameters.json``, the general-metadata file that
points at it, and the COMPONENT_METADATA (397) message that points at that.

The chain, as PX4 serves it (docs/GCS-SERVICES.md):

    REQUEST_MESSAGE 397 -> COMPONENT_METADATA {uri "mftp://etc/extras/component_general.json.xz", file_crc}
    FTP component_general.json.xz -> {"version": 1, "metadataTypes": [{"type": 1 (PARAMETER),
                                       "uri": "mftp://etc/extras/parameters.json.xz", "fileCrc": ...}]}
    FTP parameters.json.xz        -> {"version": 1, "parameters": [{"name", "type", "default", "group",
                                       "category", "shortDesc", "longDesc", "units", "min", "max",
                                       "decimalPlaces"}, ...]}

QGroundControl (``CompInfoParam`` / ``FactMetaData::createFromJsonObject``) and MAVSDK's
``component_metadata`` read these files; the schema is PX4's ``px4params/jsonout.py``: type
``"Float"`` or ``"Int32"`` (PX4 capitalises its INT32 / FLOAT), typed default / min / max, the PX4
group name, category ``"Standard"``.

Types: the registry's :class:`fc.params.ParamDef` has no type yet. The type of a parameter is
``types[name]`` if given, else the ParamDef's ``type`` attribute if it has one (``"INT32"`` /
``"FLOAT"``, any case), else FLOAT. Likewise ``decimals`` / ``group`` / ``short_desc`` /
``long_desc`` / ``values`` attributes are used when present, so extending ParamDef later needs no
change here.

CRCs are MAVLink's / PX4's CRC32 (:func:`fc.links.ftp.crc32_px4`) of the bytes served (the ``.xz``
file for the parameters, as PX4; for the general file PX4 takes the CRC of the uncompressed JSON while
serving the ``.xz``: both identify the content, which is all a client uses them for -- its cache).

pymavlink 2.4.50 has no COMPONENT_METADATA in any dialect: :class:`MAVLink_component_metadata_message`
encodes it from common.xml (time_boot_ms uint32, file_crc uint32, uri char[100]; CRC_EXTRA 182,
checked in tests against the value computed from the XML field list and against MAVSDK's decoder).
"""
from __future__ import annotations

import json
import lzma
import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as _mavlink

from fc.links.ftp import VirtualFS, crc32_px4

__all__ = [
    "GROUPS", "group_for", "param_type", "parameter_json", "general_json", "dumps",
    "MAVLink_component_metadata_message", "MSG_ID_COMPONENT_METADATA", "COMPONENT_METADATA_CRC_EXTRA",
    "COMP_METADATA_TYPE_GENERAL", "COMP_METADATA_TYPE_PARAMETER", "ComponentMetadata",
    "register_component_metadata_decoder",
]

MSG_ID_COMPONENT_METADATA = 397
COMPONENT_METADATA_CRC_EXTRA = 182  # from common.xml's field list (tests recompute it)
COMP_METADATA_TYPE_GENERAL = 0
COMP_METADATA_TYPE_PARAMETER = 1

# name prefix -> group shown by QGC (PX4's group names where PX4 has the same prefix)
GROUPS: dict[str, str] = {
    "ASMC": "Adaptive SMC",
    "SMC": "Attitude SMC",
    "STO": "Super-twisting observer",
    "ATT": "Attitude estimator",
    "EST": "Estimator",
    "EKF": "Position estimator",
    "REF": "Reference generator",
    "FC": "Flight controller",
    "MPC": "Multicopter Position Control",
    "MC": "Multicopter Attitude Control",
    "MOT": "Motors",
    "COM": "Commander",
    "NAV": "Mission",
    "MIS": "Mission",
    "RTL": "Return Mode",
    "GF": "Geofence",
    "LNDMC": "Land Detector",
    "BAT": "Battery Calibration",
    "BAT1": "Battery Calibration",
    "SIM": "SITL",
    "MAV": "MAVLink",
    "SYS": "System",
    "PD": "Payload Deliverer",
}
# finer PX4 groups inside a prefix (checked first)
_SUBGROUPS: tuple[tuple[str, str], ...] = (
    ("MC_ROLLRATE", "Multicopter Rate Control"), ("MC_PITCHRATE", "Multicopter Rate Control"),
    ("MC_YAWRATE", "Multicopter Rate Control"), ("MC_RR_", "Multicopter Rate Control"),
    ("MC_PR_", "Multicopter Rate Control"), ("MC_YR_", "Multicopter Rate Control"),
    ("MC_DTERM", "Multicopter Rate Control"),
    ("NAV_DLL", "Commander"), ("COM_DLL", "Commander"),
)


def group_for(name: str) -> str:
    """PX4-style group of a parameter, from its name prefix (the prefix itself if unknown, as QGC
    does for parameters without metadata)."""
    for prefix, group in _SUBGROUPS:
        if name.startswith(prefix):
            return group
    head = name.split("_", 1)[0]
    return GROUPS.get(head, head)


def param_type(d: Any, types: Mapping[str, str] | None = None) -> str:
    """'Int32' or 'Float' (PX4's JSON spelling) for a ParamDef-like object."""
    t = types[d.name] if types and d.name in types else d.type
    t = str(t or "FLOAT").upper()
    if t in ("INT32", "INT", "INT32_T", "6"):  # 6 = MAV_PARAM_TYPE_INT32
        return "Int32"
    if t in ("FLOAT", "REAL32", "FLOAT32", "9"):
        return "Float"
    raise ValueError(f"parameter {d.name}: type {t!r} is not INT32 or FLOAT")


def _decimals(*values: float) -> int:
    """Decimal places that show every value (of default, min, max) exactly, 0..6."""
    best = 0
    for v in values:
        if not math.isfinite(v):
            continue
        text = f"{v:.6f}".rstrip("0")
        frac = text.split(".", 1)[1] if "." in text else ""
        best = max(best, len(frac))
    return min(best, 6)


def _split_doc(doc: str) -> tuple[str, str]:
    """(shortDesc, longDesc): the first sentence / clause as a title, the whole text as the long one."""
    doc = " ".join(doc.split())
    if not doc:
        return "", ""
    cut = len(doc)
    for sep in (": ", "; ", ". ", " (", ", "):
        i = doc.find(sep, 12)  # a title of at least a few words ("1 (>= 0.5): ..." is not one)
        if 0 < i < cut:
            cut = i
    short = doc[:cut].rstrip(" .")
    if len(short) > 70:
        short = short[:67].rstrip() + "..."
    short = short[:1].upper() + short[1:]
    long = doc[:1].upper() + doc[1:]
    if long.rstrip(".").lower() == short.lower():
        long = ""  # nothing more to say than the title
    return short, long


def _num(v: float, t: str) -> int | float:
    return int(round(v)) if t == "Int32" else float(v)


def parameter_json(defs: Iterable[Any], *, types: Mapping[str, str] | None = None,
                   groups: Mapping[str, str] | None = None) -> dict:
    """PX4's parameter-metadata document for ``defs`` (ParamDef-like: name, default, min, max, unit,
    doc; optional type, decimals, group, short_desc, long_desc, values = {value: description})."""
    out = []
    for d in defs:
        t = param_type(d, types)
        short, long = _split_doc(d.doc or "")
        short = d.short or short or d.name
        p: dict[str, Any] = {
            "name": d.name,
            "type": t,
            "default": _num(d.default, t),
            "group": (groups or {}).get(d.name) or d.group or group_for(d.name),
            "category": "Standard",
            "shortDesc": short,
        }
        if long:
            p["longDesc"] = long
        if d.unit:
            p["units"] = d.unit
        if math.isfinite(d.min):
            p["min"] = _num(d.min, t)
        if math.isfinite(d.max):
            p["max"] = _num(d.max, t)
        p["decimalPlaces"] = d.decimals if d.decimals >= 0 else (0 if t == "Int32" else
                                                                  max(1, _decimals(d.default, d.min, d.max)))
        if d.values:
            p["values"] = [{"value": _num(k, t), "description": str(v)} for k, v in sorted(d.values)]
        out.append(p)
    return {"version": 1, "parameters": out}


def general_json(types: Iterable[tuple[int, str, int]]) -> dict:
    """The COMP_METADATA_TYPE_GENERAL document: ``types`` = (metadata type, uri, fileCrc) triples."""
    return {"version": 1, "metadataTypes": [{"type": int(t), "uri": uri, "fileCrc": int(crc)}
                                            for t, uri, crc in types]}


def dumps(doc: dict) -> bytes:
    """Deterministic JSON bytes (as PX4: indent 2, sorted keys), so the CRC only changes with content."""
    return json.dumps(doc, indent=2, sort_keys=True, ensure_ascii=False).encode("utf-8")


def _xz(data: bytes) -> bytes:
    return lzma.compress(data, format=lzma.FORMAT_XZ, check=lzma.CHECK_CRC64, preset=9)


# -- COMPONENT_METADATA (397), encoded from common.xml --------------------------------------------
class MAVLink_component_metadata_message(_mavlink.MAVLink_message):
    """COMPONENT_METADATA for pymavlink's encoder: ``msg.pack(mav)`` like any generated message
    (``link.enc`` is a pymavlink MAVLink object)."""

    id = MSG_ID_COMPONENT_METADATA
    msgname = "COMPONENT_METADATA"
    fieldnames = ["time_boot_ms", "file_crc", "uri"]
    ordered_fieldnames = ["time_boot_ms", "file_crc", "uri"]
    fieldtypes = ["uint32_t", "uint32_t", "char"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {"time_boot_ms": "ms"}
    native_format = bytearray(b"<IIc")
    orders = [0, 1, 2]
    lengths = [1, 1, 1]
    array_lengths = [0, 0, 100]
    crc_extra = COMPONENT_METADATA_CRC_EXTRA
    unpacker = struct.Struct("<II100s")
    instance_field = None
    instance_offset = -1

    def __init__(self, time_boot_ms: int, file_crc: int, uri: bytes | str):
        _mavlink.MAVLink_message.__init__(self, MAVLink_component_metadata_message.id,
                                          MAVLink_component_metadata_message.msgname)
        self._fieldnames = MAVLink_component_metadata_message.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        if isinstance(uri, str):
            uri = uri.encode("ascii")
        if len(uri) > 99:  # must stay zero terminated
            raise ValueError(f"COMPONENT_METADATA uri of {len(uri)} bytes (max 99)")
        self.time_boot_ms = int(time_boot_ms) & 0xFFFFFFFF
        self.file_crc = int(file_crc) & 0xFFFFFFFF
        self.uri = uri

    def pack(self, mav: _mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.time_boot_ms, self.file_crc, self.uri),
                          force_mavlink1=force_mavlink1)


def register_component_metadata_decoder() -> None:
    """Teach pymavlink's common dialect to decode 397 (for ground-station tools and tests; the fc
    itself only encodes). Idempotent."""
    _mavlink.mavlink_map.setdefault(MSG_ID_COMPONENT_METADATA, MAVLink_component_metadata_message)


@dataclass(frozen=True)
class _Served:
    path: str  # virtual path (no leading /)
    data: bytes

    @property
    def uri(self) -> str:
        return "mftp://" + self.path

    @property
    def crc(self) -> int:
        return crc32_px4(self.data)


class ComponentMetadata:
    """The metadata files of the autopilot component, built once at start (PX4: static from boot).

        meta = ComponentMetadata(store_defs)          # e.g. fc.params.all_param_defs()
        meta.install(vfs)                             # the FTP server's VirtualFS
        msg = meta.message(time_boot_ms)              # REQUEST_MESSAGE 397 -> send msg (pack(link.enc))

    ``files`` maps each virtual path to its bytes: ``etc/extras/parameters.json(.xz)`` and
    ``etc/extras/component_general.json(.xz)``; the URIs point at the ``.xz`` files, as PX4's.
    """

    DIR = "etc/extras"

    def __init__(self, defs: Iterable[Any], *, types: Mapping[str, str] | None = None,
                 groups: Mapping[str, str] | None = None, compress: bool = True):
        pj = dumps(parameter_json(list(defs), types=types, groups=groups))
        ext = ".json.xz" if compress else ".json"
        self.parameters = _Served(f"{self.DIR}/parameters{ext}", _xz(pj) if compress else pj)
        gj = dumps(general_json([(COMP_METADATA_TYPE_PARAMETER, self.parameters.uri, self.parameters.crc)]))
        self.general = _Served(f"{self.DIR}/component_general{ext}", _xz(gj) if compress else gj)
        self.files: dict[str, bytes] = {self.parameters.path: self.parameters.data,
                                        self.general.path: self.general.data}
        if compress:  # the plain JSON too, for people who look with `ftp list` / `ftp get`
            self.files[f"{self.DIR}/parameters.json"] = pj
            self.files[f"{self.DIR}/component_general.json"] = gj
        self.parameters_json = pj
        self.general_json = gj

    @property
    def uri(self) -> str:
        return self.general.uri

    @property
    def file_crc(self) -> int:
        return self.general.crc

    def install(self, vfs: VirtualFS) -> None:
        for path, data in self.files.items():
            vfs.add_bytes(path, data)

    def message(self, time_boot_ms: int) -> MAVLink_component_metadata_message:
        """COMPONENT_METADATA, the answer to REQUEST_MESSAGE (512) p1 = 397 (ACK it ACCEPTED first)."""
        return MAVLink_component_metadata_message(time_boot_ms, self.file_crc, self.uri)

    def packed(self, mav: _mavlink.MAVLink, time_boot_ms: int) -> bytes:
        """The whole COMPONENT_METADATA frame as ``mav`` (the link's encoder: ids, sequence, signing)
        would send it."""
        return self.message(time_boot_ms).pack(mav)

    def request_message(self, param1: float, time_boot_ms: int) -> MAVLink_component_metadata_message | None:
        """For a REQUEST_MESSAGE dispatch entry: the message if ``param1`` asks for 397, else None."""
        try:
            wanted = int(param1) == MSG_ID_COMPONENT_METADATA and float(param1) == MSG_ID_COMPONENT_METADATA
        except (TypeError, ValueError, OverflowError):
            return None
        return self.message(time_boot_ms) if wanted else None
