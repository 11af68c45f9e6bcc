"""Parameter metadata (fc/param_metadata.py): PX4's parameters.json from the registry, the general
metadata file, COMPONENT_METADATA (397) encoded from common.xml, and MAVSDK's component_metadata
plugin reading all of it over MAVLink FTP from a small test autopilot."""
from __future__ import annotations

import json
import lzma

import pytest
from mav_autopilot import MiniAutopilot, free_udp_port, run_mavsdk
from pymavlink.dialects.v20 import common as mavlink

from fc.links.ftp import VirtualFS, crc32_px4
from fc.param_metadata import (
    COMPONENT_METADATA_CRC_EXTRA,
    ComponentMetadata,
    MAVLink_component_metadata_message,
    group_for,
    parameter_json,
    register_component_metadata_decoder,
)
from fc.params import ParamDef
from fc.registry import all_param_defs

# QGroundControl's FactMetaData::_rgKnownTypeStrings
QGC_TYPES = {"Uint8", "Int8", "Uint16", "Int16", "Uint32", "Int32", "Uint64", "Int64", "Float", "Double",
             "String", "Bool", "ElapsedSeconds", "Custom"}

# common.xml, message 397, field lines as in mavlink/mavlink (descriptions shortened)
COMPONENT_METADATA_XML = """<?xml version="1.0"?>
<mavlink>
  <version>3</version>
  <messages>
    <message id="397" name="COMPONENT_METADATA">
      <description>Component metadata message.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since system boot).</field>
      <field type="uint32_t" name="file_crc">CRC32 of the general metadata file.</field>
      <field type="char[100]" name="uri">MAVLink FTP URI for the general metadata file.</field>
    </message>
  </messages>
</mavlink>
"""


TypedDef = ParamDef


def test_every_registry_parameter_is_described_as_px4_and_qgc_read_it():
    defs = all_param_defs()
    doc = parameter_json(defs)
    assert doc["version"] == 1  # QGC's CompInfoParam accepts version 1 only
    params = doc["parameters"]
    assert [p["name"] for p in params] == [d.name for d in defs]
    for p, d in zip(params, defs):
        assert p["type"] in QGC_TYPES and p["type"] == {"FLOAT": "Float", "INT32": "Int32"}[d.type]
        assert p["min"] == d.min and p["max"] == d.max and p["default"] == d.default
        assert p["min"] <= p["default"] <= p["max"]  # QGC refuses a default outside the range
        assert p["shortDesc"] and len(p["shortDesc"]) <= 70 and not p["shortDesc"][0].islower()
        assert p.get("units", "") == d.unit
        assert isinstance(p["decimalPlaces"], int) and (p["decimalPlaces"] == 0 if d.type == "INT32"
                                                        else 1 <= p["decimalPlaces"] <= 6)
        assert p["category"] == "Standard" and p["group"]
        if "longDesc" in p:
            assert p["longDesc"].lower().startswith(d.doc[:10].lower())
    by = {p["name"]: p for p in params}
    assert by["ASMC_GAMMA"]["group"] == "Adaptive SMC"
    assert by["STO_Z_ALPHA"]["group"] == "Super-twisting observer"
    assert by["MPC_XY_P"]["group"] == "Multicopter Position Control"
    assert by["MC_ROLLRATE_P"]["group"] == "Multicopter Rate Control"
    assert by["MC_ROLL_P"]["group"] == "Multicopter Attitude Control"
    assert by["COM_DISARM_LAND"]["group"] == "Commander"
    assert by["ASMC_M0"]["units"] == "kg" and by["ASMC_M0"]["decimalPlaces"] == 3  # shows 0.486
    assert "mass" in by["ASMC_M0"]["shortDesc"].lower()


def test_types_come_from_the_paramdef_or_an_override():
    defs = [TypedDef("SYS_AUTOSTART", 4001, 0, 9_999_999, "", "Auto-start script index", type="INT32"),
            TypedDef("BAT1_N_CELLS", 4, 1, 16, "", "Number of cells"),
            TypedDef("XYZ_GAIN", 0.25, 0.0, 1.0, "1/s", "Horizontal gain: with a longer text", type="FLOAT")]
    by = {p["name"]: p for p in parameter_json(defs, types={"BAT1_N_CELLS": "INT32"})["parameters"]}
    assert by["SYS_AUTOSTART"]["type"] == "Int32" and by["SYS_AUTOSTART"]["default"] == 4001
    assert isinstance(by["SYS_AUTOSTART"]["max"], int) and by["SYS_AUTOSTART"]["decimalPlaces"] == 0
    assert by["BAT1_N_CELLS"]["type"] == "Int32" and by["BAT1_N_CELLS"]["group"] == "Battery Calibration"
    assert by["XYZ_GAIN"]["type"] == "Float" and by["XYZ_GAIN"]["group"] == "XYZ"  # unknown prefix: itself
    assert by["XYZ_GAIN"]["shortDesc"] == "Horizontal gain"
    assert by["XYZ_GAIN"]["longDesc"] == "Horizontal gain: with a longer text"
    assert "longDesc" not in by["BAT1_N_CELLS"]  # nothing more than the title
    with pytest.raises(ValueError, match="XYZ_GAIN"):
        parameter_json([TypedDef("XYZ_GAIN", 0.0, 0.0, 1.0, type="STRING")])
    assert group_for("SIM_BAT_DRAIN") == "SITL" and group_for("PD_GRIPPER_EN") == "Payload Deliverer"


def test_general_file_points_at_the_parameter_file_with_its_crc():
    meta = ComponentMetadata(all_param_defs())
    assert meta.uri == "mftp://etc/extras/component_general.json.xz"  # PX4's URI
    general = json.loads(lzma.decompress(meta.files["etc/extras/component_general.json.xz"]))
    assert general["version"] == 1
    (entry,) = general["metadataTypes"]
    assert entry["type"] == 1 and entry["uri"] == "mftp://etc/extras/parameters.json.xz"
    xz = meta.files["etc/extras/parameters.json.xz"]
    assert entry["fileCrc"] == crc32_px4(xz)
    assert lzma.decompress(xz) == meta.parameters_json == meta.files["etc/extras/parameters.json"]
    assert meta.file_crc == crc32_px4(meta.files["etc/extras/component_general.json.xz"])
    # deterministic: the same registry gives the same bytes and CRCs (clients cache by CRC)
    assert ComponentMetadata(all_param_defs()).file_crc == meta.file_crc
    vfs = VirtualFS()
    meta.install(vfs)
    assert [e.name for e in vfs.listdir("etc/extras")] == ["component_general.json", "component_general.json.xz",
                                                          "parameters.json", "parameters.json.xz"]


def test_component_metadata_crc_extra_from_the_xml_definition(tmp_path):
    from pymavlink.generator import mavparse

    xml = tmp_path / "cm.xml"
    xml.write_text(COMPONENT_METADATA_XML)
    parsed = mavparse.MAVXML(str(xml), mavparse.PROTOCOL_2_0)
    (m,) = parsed.message
    assert m.id == 397
    assert m.crc_extra == COMPONENT_METADATA_CRC_EXTRA == MAVLink_component_metadata_message.crc_extra == 182
    assert m.wire_length == MAVLink_component_metadata_message.unpacker.size == 108


def test_component_metadata_frame_bytes_and_round_trip():
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = MAVLink_component_metadata_message(123456, 0xDEADBEEF, "mftp://etc/extras/component_general.json.xz")
    frame = msg.pack(enc)
    assert frame[0] == 0xFD and frame[7:10] == bytes([397 & 0xFF, (397 >> 8) & 0xFF, 0])
    n = frame[1]  # MAVLink 2 trims the zeros at the end of the payload
    payload = frame[10:10 + n]
    assert payload[:8] == (123456).to_bytes(4, "little") + (0xDEADBEEF).to_bytes(4, "little")
    assert payload[8:] == b"mftp://etc/extras/component_general.json.xz"
    # the X.25 CRC over header, payload and CRC_EXTRA 182, as every MAVLink decoder checks it
    from pymavlink.generator.mavcrc import x25crc
    crc = x25crc(frame[1:10 + n])
    crc.accumulate(bytes([182]))
    assert frame[10 + n:12 + n] == crc.crc.to_bytes(2, "little")
    register_component_metadata_decoder()
    dec = mavlink.MAVLink(None)
    (back,) = dec.parse_buffer(frame)
    assert back.get_type() == "COMPONENT_METADATA"
    assert (back.time_boot_ms, back.file_crc) == (123456, 0xDEADBEEF)
    assert back.uri.rstrip(b"\0") == b"mftp://etc/extras/component_general.json.xz"
    with pytest.raises(ValueError):
        MAVLink_component_metadata_message(0, 0, "x" * 100)  # no room for the terminating zero


def test_request_message_helpers():
    meta = ComponentMetadata(all_param_defs())
    enc = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    m = meta.request_message(397.0, 42)
    assert m is not None and (m.time_boot_ms, m.file_crc) == (42, meta.file_crc)
    for p1 in (148.0, 397.5, float("nan"), float("inf")):
        assert meta.request_message(p1, 0) is None
    frame = meta.packed(enc, 7)
    assert frame[5] == 3 and frame[7] == 397 & 0xFF and meta.uri.encode() in frame


def test_mavsdk_component_metadata_reads_the_parameters_over_ftp(tmp_path):
    meta = ComponentMetadata(all_param_defs())
    vfs = VirtualFS()
    meta.install(vfs)
    port = free_udp_port()
    with MiniAutopilot(port, vfs=vfs, metadata=meta) as ap:
        r = run_mavsdk(port, "metadata", home=tmp_path, timeout=90)  # an empty cache: it must download
        assert r["ok"], r
        assert r["types"] == [1]
        assert r["parameter_json"].encode() == meta.parameters_json  # inflated from our .xz by MAVSDK
        assert (512, 397.0) in ap.commands  # asked with REQUEST_MESSAGE 397, decoded our message
        assert ap.stats_opens() >= 2  # general file, then the parameter file, over FTP
    params = json.loads(r["parameter_json"])["parameters"]
    assert {p["name"] for p in params} == {d.name for d in all_param_defs()}
    assert not ap.errors
