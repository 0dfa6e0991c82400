"""The XTCE mission database, generated from the flight software's datasheet.

``python -m blacklion.ground.xtce [OUT]`` (default ``ground/mdb/blacklion.xml``; ``make mdb``)
writes one XTCE 1.2 SpaceSystem ``BlackLion`` describing every telecommand and telemetry packet
of ``fsw/datasheet.toml``, so the ground (Yamcs, or the headless station through
space-packet-parser and ``blacklion.ground.mdb``) and the flight software share one source of
truth. The file is generated, never committed, never edited.

Layout (the names both backends see):

- Telemetry: abstract ``CCSDSPacket`` (primary header: ``VERSION``, ``TYPE``, ``SEC_HDR_FLG``,
  ``PKT_APID``, ``SEQ_FLGS``, ``SRC_SEQ_CTR``, ``PKT_LEN`` — space-packet-parser's names) ->
  abstract ``CFSTelemetryPacket`` (restricted to TYPE = 0 and SEC_HDR_FLG = 1; the cFS time
  secondary header ``TM_SECONDS``, ``TM_SUBSECONDS``) -> one concrete container per packet
  (``ADCS_HK``), restricted to its APID. A parser picks the packet by APID.
- Telemetry parameter names: ``<PACKET>_<field>``; an array field of count n becomes n scalar
  parameters ``<PACKET>_<field>_<i>`` (neither tool decodes XTCE arrays the same way). The
  procedure API's name (``ADCS_HK.att_lock``, ``ADCS_HK.sigma_est[0]``) is each parameter's
  alias in the ``blacklion`` alias namespace; ``parameter_name``/``api_name`` convert.
- Enumerated fields (``enum = ...`` in the datasheet) are EnumeratedParameterTypes: their
  engineering value is the label (``"MONITOR"``), their raw value the number.
- A field with a ``unit``, ``calibration`` or ``limits`` has its own parameter type
  ``<PACKET>_<field>_t`` (the elements of an array share it): ``UnitSet``; a
  ``PolynomialCalibrator`` in its encoding (the type is then a float); its limits as
  ``StaticAlarmRanges`` (soft: ``WarningRange``, hard: ``CriticalRange``) in a ``DefaultAlarm``,
  or, with ``when``, in a ``ContextAlarm`` whose ``ContextMatch`` compares that field of the
  packet. Yamcs raises these alarms; the headless station reads the same ranges from this file
  (``blacklion.ground.mdb``, ``limits``).
- Telecommands: abstract MetaCommand ``CFS_COMMAND`` whose container is the primary header
  (version 0, type 1, secondary header 1, ``ccsds_apid``, sequence flags 3, sequence count and
  length 0 — filled by the link: Yamcs's cFS post-processor, or ``blacklion.ground.mdb``) and
  the cFS command secondary header (``function_code``, ``checksum`` 0 — filled by the link). Each
  command extends it, assigning ``ccsds_apid`` and ``function_code``, and adds its arguments
  with their valid ranges (the type's range) or enumerations.
"""

from __future__ import annotations

import hashlib
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from blacklion.fsw import datasheet as dsm

NS = "http://www.omg.org/spec/XTCE/20180204"
ALIAS_NS = "blacklion"
SPACE_SYSTEM = "BlackLion"
ROOT_CONTAINER = "CCSDSPacket"
TM_CONTAINER = "CFSTelemetryPacket"
TC_BASE = "CFS_COMMAND"
DEFAULT_OUT = Path(__file__).resolve().parents[3] / "ground" / "mdb" / "blacklion.xml"
BANNER = "generated from fsw/datasheet.toml by blacklion.ground.xtce — do not edit"

#: (name, bits, value or None for the argument of that name) of the telecommand primary header
TC_PRIMARY = [
    ("ccsds_version", 3, 0),
    ("ccsds_type", 1, 1),
    ("ccsds_sec_hdr_flag", 1, 1),
    ("ccsds_apid", 11, None),
    ("ccsds_seq_flags", 2, 3),
    ("ccsds_seq_count", 14, 0),
    ("ccsds_length", 16, 0),
]
#: telemetry primary header parameters (space-packet-parser's names) and their bits
TM_PRIMARY = [
    ("VERSION", 3),
    ("TYPE", 1),
    ("SEC_HDR_FLG", 1),
    ("PKT_APID", 11),
    ("SEQ_FLGS", 2),
    ("SRC_SEQ_CTR", 14),
    ("PKT_LEN", 16),
]
TM_SECONDARY_PREFIX = "TM_"  # TM_SECONDS, TM_SUBSECONDS

_INT_RANGE = {
    "u8": (0, 0xFF),
    "u16": (0, 0xFFFF),
    "u32": (0, 0xFFFFFFFF),
    "u64": (0, 2**64 - 1),
    "i32": (-(2**31), 2**31 - 1),
    "i64": (-(2**63), 2**63 - 1),
}


def parameter_name(packet: str, field: str, index: int | None = None) -> str:
    """The XTCE parameter of a telemetry field (``ADCS_HK``, ``sigma_est``, 0 ->
    ``ADCS_HK_sigma_est_0``)."""
    return f"{packet}_{field}" if index is None else f"{packet}_{field}_{index}"


def api_name(packet: str, field: str, index: int | None = None) -> str:
    """The procedure API's name of a telemetry field (``ADCS_HK.sigma_est[0]``)."""
    return f"{packet}.{field}" if index is None else f"{packet}.{field}[{index}]"


def telemetry_names(ds: dsm.Datasheet) -> dict[str, str]:
    """Procedure API name -> XTCE parameter name, for every telemetry field of the datasheet
    (header fields included: ``ADCS_HK.seconds`` -> ``TM_SECONDS``)."""
    out = {}
    for p in ds.telemetry.values():
        for f in ds.raw["telemetry"]["secondary_header"]:
            out[api_name(p.name, f["name"])] = TM_SECONDARY_PREFIX + f["name"].upper()
        for f in p.fields:
            if f.count == 1:
                out[api_name(p.name, f.name)] = parameter_name(p.name, f.name)
            else:
                for i in range(f.count):
                    out[api_name(p.name, f.name, i)] = parameter_name(p.name, f.name, i)
    return out


def _q(tag: str) -> str:
    return f"{{{NS}}}{tag}"


def _el(parent, tag: str, **attrib) -> ET.Element:
    return ET.SubElement(parent, _q(tag), {k: str(v) for k, v in attrib.items()})


def _describe(attrib: dict, text: str) -> dict:
    if text:
        attrib["shortDescription"] = text
    return attrib


def _int_encoding(parent, bits: int, signed: bool) -> None:
    _el(
        parent,
        "IntegerDataEncoding",
        sizeInBits=bits,
        encoding="twosComplement" if signed else "unsigned",
    )


def _type_name(t: str, suffix: str = "t") -> str:
    """``u32`` -> ``uint32_t``, ``i64`` -> ``int64_t``, ``f32`` -> ``float32_t``."""
    kind = {"u": "uint", "i": "int", "f": "float"}[t[0]]
    return f"{kind}{dsm.TYPES[t][1] * 8}_{suffix}"


def build(ds: dsm.Datasheet) -> ET.ElementTree:
    """The XTCE document of a datasheet (deterministic: same datasheet, same bytes)."""
    root = ET.Element(
        _q("SpaceSystem"),
        {"name": SPACE_SYSTEM, "shortDescription": f"{ds.board['name']} mission database"},
    )
    _el(root, "Header", version=ds.board["version"], validationStatus="Working")
    _Telemetry(ds, root).build()
    _Telecommands(ds, root).build()
    return ET.ElementTree(root)


def _enumeration(t, ds: dsm.Datasheet, enum: str) -> None:
    lst = _el(t, "EnumerationList")
    for label, value in ds.enums[enum].items():
        _el(lst, "Enumeration", value=value, label=label)


def _int_type(parent, tag: str, name: str, bits: int, signed: bool):
    return _el(parent, tag, name=name, signed=str(signed).lower(), sizeInBits=bits)


def _raw_int(parent, bits: int, signed: bool):
    return _el(
        parent,
        "IntegerDataEncoding",
        sizeInBits=bits,
        encoding="twosComplement" if signed else "unsigned",
    )


class _Telemetry:
    """TelemetryMetaData: the parameter types (shared by type where they can be), the
    parameters and the containers of the primary header, the secondary header and each
    telemetry packet."""

    def __init__(self, ds: dsm.Datasheet, root):
        self.ds = ds
        tm = _el(root, "TelemetryMetaData")
        self.ptypes = _el(tm, "ParameterTypeSet")
        self.params = _el(tm, "ParameterSet")
        self.containers = _el(tm, "ContainerSet")
        self.made: set[str] = set()

    def build(self) -> None:
        for name, bits in TM_PRIMARY:
            self.parameter(name, self.bits_type(bits), "CCSDS primary header")
        self.container(
            ROOT_CONTAINER,
            [n for n, _ in TM_PRIMARY],
            abstract=True,
            description="CCSDS space packet primary header",
        )
        self._secondary_header()
        for p in self.ds.telemetry.values():
            entries = []
            for f in p.fields:
                ref = self.typed_field(p.name, f)
                for i in [None] if f.count == 1 else range(f.count):
                    name = parameter_name(p.name, f.name, i)
                    self.parameter(name, ref, f.description, api_name(p.name, f.name, i))
                    entries.append(name)
            self.container(
                p.name,
                entries,
                base=TM_CONTAINER,
                criteria=[("PKT_APID", p.apid)],
                description=p.description,
            )

    def _secondary_header(self) -> None:
        sec = []
        for f in self.ds.raw["telemetry"]["secondary_header"]:
            name = TM_SECONDARY_PREFIX + f["name"].upper()
            ref = self.field_type(f["type"], None)
            if f.get("unit"):
                field = dsm.Field(f["name"].upper(), f["type"], 1, 0, unit=f["unit"])
                ref = self.typed_field("TM", field)
            self.parameter(name, ref, "cFS telemetry secondary header (MET)")
            sec.append(name)
        self.container(
            TM_CONTAINER,
            sec,
            abstract=True,
            base=ROOT_CONTAINER,
            criteria=[("TYPE", 0), ("SEC_HDR_FLG", 1)],
            description="cFS telemetry packet: time secondary header",
        )

    def bits_type(self, bits: int) -> str:
        name = f"uint{bits}_t"
        if name not in self.made:
            self.made.add(name)
            t = _el(self.ptypes, "IntegerParameterType", name=name, signed="false", sizeInBits=bits)
            _int_encoding(t, bits, False)
        return name

    def field_type(self, f_type: str, enum: str | None) -> str:
        """The shared parameter type of a field type (or of an enumeration over it)."""
        bits = dsm.TYPES[f_type][1] * 8
        name = _type_name(f_type) if enum is None else f"{enum}_{f_type}_t"
        if name in self.made:
            return name
        self.made.add(name)
        if enum is not None:
            t = _el(self.ptypes, "EnumeratedParameterType", name=name)
            _int_encoding(t, bits, f_type.startswith("i"))
            _enumeration(t, self.ds, enum)
        elif f_type.startswith("f"):
            t = _el(self.ptypes, "FloatParameterType", name=name, sizeInBits=bits)
            _el(t, "FloatDataEncoding", sizeInBits=bits, encoding="IEEE754_1985")
        else:
            signed = f_type.startswith("i")
            t = _int_type(self.ptypes, "IntegerParameterType", name, bits, signed)
            _int_encoding(t, bits, signed)
        return name

    def typed_field(self, packet: str, f: dsm.Field) -> str:
        """The parameter type of one field: shared by type (and enumeration) when it has no
        unit, calibration or limits; else its own ``<PACKET>_<field>_t`` with them."""
        if not (f.unit or f.calibration or f.limits):
            return self.field_type(f.type, f.enum)
        name = f"{packet}_{f.name}_t"
        bits = dsm.TYPES[f.type][1] * 8
        signed = f.type.startswith("i")
        if f.enum is not None:
            if f.calibration or f.limits:
                raise dsm.DatasheetError(
                    f"packet {packet}.{f.name}: no calibration or limits on an enumeration"
                )
            t = _el(self.ptypes, "EnumeratedParameterType", name=name)
            _units(t, f.unit)
            _int_encoding(t, bits, signed)
            _enumeration(t, self.ds, f.enum)
            return name
        if f.type.startswith("f"):
            t = _el(self.ptypes, "FloatParameterType", name=name, sizeInBits=bits)
            _units(t, f.unit)
            enc = _el(t, "FloatDataEncoding", sizeInBits=bits, encoding="IEEE754_1985")
        elif f.calibration:  # counts in, a float out
            t = _el(self.ptypes, "FloatParameterType", name=name, sizeInBits=64)
            _units(t, f.unit)
            enc = _raw_int(t, bits, signed)
        else:
            t = _int_type(self.ptypes, "IntegerParameterType", name, bits, signed)
            _units(t, f.unit)
            enc = _raw_int(t, bits, signed)
        if f.calibration:
            poly = _el(_el(enc, "DefaultCalibrator"), "PolynomialCalibrator")
            for k, c in enumerate(f.calibration):
                _el(poly, "Term", coefficient=_g(c), exponent=k)
        if f.limits is not None:
            _alarms(t, packet, f.limits)
        return name

    def parameter(self, name: str, type_ref: str, description: str = "", alias: str = "") -> None:
        p = _el(
            self.params,
            "Parameter",
            **_describe({"name": name, "parameterTypeRef": type_ref}, description),
        )
        if alias:
            _el(_el(p, "AliasSet"), "Alias", nameSpace=ALIAS_NS, alias=alias)

    def container(self, name, entries, *, abstract=False, base=None, criteria=(), description=""):
        c = _el(
            self.containers,
            "SequenceContainer",
            **_describe({"name": name, "abstract": str(abstract).lower()}, description),
        )
        el = _el(c, "EntryList")
        for e in entries:
            _el(el, "ParameterRefEntry", parameterRef=e)
        if base is None:
            return
        b = _el(_el(c, "BaseContainer", containerRef=base), "RestrictionCriteria")
        if len(criteria) > 1:
            b = _el(b, "ComparisonList")
        for ref, value in criteria:
            _el(
                b,
                "Comparison",
                parameterRef=ref,
                value=value,
                comparisonOperator="==",
                useCalibratedValue="false",
            )


def _alarms(t, packet: str, lim) -> None:
    """A field's soft and hard limits: always, or in the context of another parameter."""
    if lim.when is None:
        ranges = _el(_el(t, "DefaultAlarm"), "StaticAlarmRanges")
    else:
        ca = _el(_el(t, "ContextAlarmList"), "ContextAlarm")
        ranges = _el(ca, "StaticAlarmRanges")
    for key, tag in (("soft", "WarningRange"), ("hard", "CriticalRange")):
        r = getattr(lim, key)
        if r is not None:
            _el(ranges, tag, minInclusive=_g(r[0]), maxInclusive=_g(r[1]))
    if lim.when is not None:
        other, value = lim.when
        _el(
            _el(ca, "ContextMatch"),
            "Comparison",
            parameterRef=parameter_name(packet, other),
            value=value,
            comparisonOperator="==",
            useCalibratedValue="true",
        )


class _Telecommands:
    """CommandMetaData: the abstract base command (the CCSDS primary header and the cFS
    command secondary header) and one MetaCommand per telecommand, with its arguments' types
    and its verifiers."""

    def __init__(self, ds: dsm.Datasheet, root):
        self.ds = ds
        cm = _el(root, "CommandMetaData")
        self.atypes = _el(cm, "ArgumentTypeSet")
        self.commands = _el(cm, "MetaCommandSet")
        self.made: set[str] = set()

    def build(self) -> None:
        self._base()
        specs = {c["name"]: c for c in self.ds.raw["telecommand"]["commands"]}
        for cmd in self.ds.commands.values():
            self._command(cmd, {a["name"]: a for a in specs[cmd.name]["args"]})

    def _base(self) -> None:
        sec_tc = self.ds.raw["telecommand"]["secondary_header"]
        if [(f["name"], f["type"]) for f in sec_tc] != [
            ("function_code", "u8"),
            ("checksum", "u8"),
        ]:
            raise dsm.DatasheetError(
                "telecommand.secondary_header: expected function_code, checksum"
            )
        base = _el(
            self.commands,
            "MetaCommand",
            name=TC_BASE,
            abstract="true",
            shortDescription="CCSDS telecommand with the cFS command secondary header",
        )
        al = _el(base, "ArgumentList")
        apid_t = self.int_arg_type("apid_arg_t", 11, False, 0, 0x7FF)
        _el(al, "Argument", name="ccsds_apid", argumentTypeRef=apid_t)
        code_t = self.int_arg_type("function_code_arg_t", 8, False, 0, 127)
        _el(al, "Argument", name="function_code", argumentTypeRef=code_t)
        cc = _el(base, "CommandContainer", name=TC_BASE)
        el = _el(cc, "EntryList")
        for name, bits, value in TC_PRIMARY:
            if value is None:
                _el(el, "ArgumentRefEntry", argumentRef=name)
            else:
                _el(
                    el, "FixedValueEntry", name=name, binaryValue=_hex(value, bits), sizeInBits=bits
                )
        _el(el, "ArgumentRefEntry", argumentRef="function_code")
        _el(el, "FixedValueEntry", name="checksum", binaryValue="00", sizeInBits=8)

    def _command(self, cmd, arg_specs: dict) -> None:
        m = _el(self.commands, "MetaCommand", **_describe({"name": cmd.name}, cmd.description))
        asl = _el(_el(m, "BaseMetaCommand", metaCommandRef=TC_BASE), "ArgumentAssignmentList")
        _el(asl, "ArgumentAssignment", argumentName="ccsds_apid", argumentValue=self.ds.tc_apid)
        _el(asl, "ArgumentAssignment", argumentName="function_code", argumentValue=cmd.code)
        if cmd.args:
            al = _el(m, "ArgumentList")
            for a in cmd.args:
                ref = self.arg_type(cmd.name, a, arg_specs[a.name])
                _el(
                    al,
                    "Argument",
                    **_describe({"name": a.name, "argumentTypeRef": ref}, a.description),
                )
        cc = _el(m, "CommandContainer", name=cmd.name)
        el = _el(cc, "EntryList")
        for a in cmd.args:
            _el(el, "ArgumentRefEntry", argumentRef=a.name)
        _el(cc, "BaseContainer", containerRef=TC_BASE)
        if VERIFIER_PACKET in self.ds.telemetry:
            _verifiers(m, cmd.code)

    def int_arg_type(self, name: str, bits: int, signed: bool, lo: int, hi: int) -> str:
        if name not in self.made:
            self.made.add(name)
            t = _int_type(self.atypes, "IntegerArgumentType", name, bits, signed)
            _int_encoding(t, bits, signed)
            _el(_el(t, "ValidRangeSet"), "ValidRange", minInclusive=lo, maxInclusive=hi)
        return name

    def arg_type(self, cmd: str, a: dsm.Field, spec: dict) -> str:
        bits = dsm.TYPES[a.type][1] * 8
        if a.count != 1:
            raise dsm.DatasheetError(f"command {cmd}.{a.name}: array arguments not supported")
        if a.enum is not None:
            name = f"{a.enum}_{a.type}_arg_t"
            if name not in self.made:
                self.made.add(name)
                t = _el(self.atypes, "EnumeratedArgumentType", name=name)
                _int_encoding(t, bits, a.type.startswith("i"))
                _enumeration(t, self.ds, a.enum)
            return name
        if a.type.startswith("f"):
            name = f"{cmd}_{a.name}_arg_t"
            t = _el(self.atypes, "FloatArgumentType", name=name, sizeInBits=bits)
            _el(t, "FloatDataEncoding", sizeInBits=bits, encoding="IEEE754_1985")
            bounds = {
                k: spec[s]
                for k, s in (("minInclusive", "min"), ("maxInclusive", "max"))
                if s in spec
            }
            if bounds:
                _el(_el(t, "ValidRangeSet"), "ValidRange", **bounds)
            return name
        lo, hi = _INT_RANGE[a.type]
        lo, hi = spec.get("min", lo), spec.get("max", hi)
        plain = (lo, hi) == _INT_RANGE[a.type]
        name = _type_name(a.type, "arg_t") if plain else f"{cmd}_{a.name}_arg_t"
        return self.int_arg_type(name, bits, a.type.startswith("i"), lo, hi)


#: the acknowledgment the command verifiers wait for: the FSW's EVENT packet (CMD_ACCEPTED or
#: CMD_REJECTED with the command's function code), within VERIFIER_TIMEOUT_S
VERIFIER_PACKET = "EVENT"
VERIFIER_TIMEOUT_S = 10.0


def _verifiers(m, code: int) -> None:
    """Complete: the FSW's CMD_ACCEPTED event of this function code; Failed: its CMD_REJECTED
    (Yamcs shows the command's verifier OK or NOK, else timeout)."""
    vs = _el(m, "VerifierSet")
    for tag, event in (("CompleteVerifier", "CMD_ACCEPTED"), ("FailedVerifier", "CMD_REJECTED")):
        v = _el(vs, tag)
        cl = _el(v, "ComparisonList")
        _el(cl, "Comparison", parameterRef=parameter_name(VERIFIER_PACKET, "event"), value=event)
        _el(
            cl,
            "Comparison",
            parameterRef=parameter_name(VERIFIER_PACKET, "function_code"),
            value=code,
        )
        _el(
            v,
            "CheckWindow",
            timeToStartChecking="PT0S",
            timeToStopChecking=f"PT{VERIFIER_TIMEOUT_S:g}S",
            timeWindowIsRelativeTo="commandRelease",
        )


def _units(t, unit: str) -> None:
    if unit:
        _el(_el(t, "UnitSet"), "Unit").text = unit


def _g(x: float) -> str:
    """A number as XTCE writes it: integers without a fraction, else repr (exact)."""
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def _hex(value: int, bits: int) -> str:
    return f"{value:0{2 * ((bits + 7) // 8)}X}"


def datasheet_digest(ds: dsm.Datasheet) -> str:
    return hashlib.sha256(Path(ds.path).read_bytes()).hexdigest()


def render(ds: dsm.Datasheet) -> bytes:
    """The file's bytes: banner (with the datasheet's sha256, so a stale file is detected),
    then the document."""
    ET.register_namespace("", NS)
    tree = build(ds)
    ET.indent(tree, "  ")
    root = tree.getroot()
    assert root is not None  # build() made the document
    body = ET.tostring(root, encoding="unicode")
    head = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f"<!-- {BANNER} -->\n"
        f"<!-- datasheet sha256 {datasheet_digest(ds)} -->\n"
    )
    return (head + body + "\n").encode()


def write(out: str | Path = DEFAULT_OUT, ds: dsm.Datasheet | None = None) -> Path:
    """Write the XTCE file (atomically; unchanged bytes are only touched, for make)."""
    ds = ds or dsm.load()
    out = Path(out)
    data = render(ds)
    if out.exists() and out.read_bytes() == data:
        out.touch()
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(out)
    return out


def main(argv: list[str]) -> int:
    if len(argv) > 1 or (argv and argv[0].startswith("-")):
        print(
            "usage: python -m blacklion.ground.xtce [OUT]  (default ground/mdb/blacklion.xml)",
            file=sys.stderr,
        )
        return 2
    print(write(argv[0] if argv else DEFAULT_OUT))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
