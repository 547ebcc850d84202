"""KUKA RSI XML datagrams: strict parsing and building of ``<Rob>`` and ``<Sen>`` messages.

The controller sends one ``<Rob Type="KUKA">`` datagram per interpolation cycle (4 ms) and the PC
answers with one ``<Sen Type="...">`` datagram (FACTS.md, "KUKA RSI")::

    <Rob Type="KUKA">
      <RIst X="445.0" Y="0.0" Z="890.0" A="0.0" B="90.0" C="0.0"/>   Cartesian actual, mm / deg
      <RSol X="445.0" Y="0.0" Z="890.0" A="0.0" B="90.0" C="0.0"/>   Cartesian set point
      <AIPos A1="0.0" A2="-90.0" A3="90.0" A4="0.0" A5="0.0" A6="0.0"/>   axis actual, deg
      <ASPos A1="0.0" A2="-90.0" A3="90.0" A4="0.0" A5="0.0" A6="0.0"/>   axis set point, deg
      <Delay D="0"/>                                                  consecutive late replies
      <IPOC>4208</IPOC>                                               cycle counter
    </Rob>

    <Sen Type="ImFree"><AK A1="0.0000" ... A6="0.0000"/><Stop>0</Stop><IPOC>4208</IPOC></Sen>

Degrees and millimetres exist only in the XML: the parsed messages hold radians and metres.

Parsing is strict because a datagram that is misread becomes a robot motion: anything oversized
(more than 1024 bytes), not ASCII, not well formed, truncated, carrying a DOCTYPE / ENTITY / comment
/ CDATA / processing instruction (no entity is ever declared, so none is expanded), missing a
required element, repeating an element, carrying unexpected attributes or a non-finite number
raises :class:`RsiMessageError` with a short machine-readable ``reason`` and a human-readable
message. Unknown child elements are ignored, because a controller-side RSI configuration may add
fields (digital I/O, technology parameters, status strings) that the driver does not use.

What real controllers and configurations differ in, and is accepted:

- the root's type attribute is spelled ``Type`` or ``TYPE`` (one of them; its value is not used);
- the five predefined character references (``&amp;`` ...) and numeric ones (``&#38;``) are
  well-formed XML and are accepted in elements the driver does not read (a status string);
  in the elements it reads (``AIPos``, ``ASPos``, ``RIst``, ``RSol``, ``Delay``, ``IPOC``;
  ``AK`` and ``Stop`` in a ``<Sen>``) they are refused, a number has no business holding one;
- ``<Delay D=""/>`` (as in the manual's template) reads as 0, and ``Delay`` may be absent;
- ``ASPos`` may be absent (:attr:`RobMessage.q_setpoint` is then None).

Required in a ``<Rob>``: ``AIPos`` and ``IPOC``.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

#: Largest datagram accepted or produced, bytes (the usual RSI buffer size).
MAX_DATAGRAM_BYTES = 1024
AXIS_NAMES = ("A1", "A2", "A3", "A4", "A5", "A6")
CARTESIAN_NAMES = ("X", "Y", "Z", "A", "B", "C")
_XML_DECLARATION = re.compile(rb"^\s*<\?xml[^<>?]*\?>")
_TYPE_NAME = re.compile(r"^[A-Za-z0-9_]{1,32}$")
_INTEGER = re.compile(r"^\s*[0-9]{1,20}\s*$")
#: A character reference inside an element the driver reads (its attributes or its text).
_REFERENCE_IN_READ_FIELD = re.compile(
    rb"<(?:AIPos|ASPos|RIst|RSol|Delay|AK)\b[^>]*&|<(?:IPOC|Stop)\s*>[^<]*&"
)
#: The spellings of the root element's type attribute seen on controllers.
TYPE_ATTRIBUTES = ("Type", "TYPE")


class RsiMessageError(ValueError):
    """A datagram that must not reach the robot. ``reason`` is a short code for statistics:
    ``oversized``, ``encoding``, ``forbidden_markup``, ``malformed``, ``bad_root``,
    ``missing_field``, ``duplicate_field``, ``bad_attributes``, ``bad_number``, ``non_finite``."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


@dataclass(frozen=True)
class CartesianPose:
    """A Cartesian pose as RSI reports it: position (m) and KUKA A, B, C Euler angles (rad)."""

    p: np.ndarray
    abc: np.ndarray


@dataclass(frozen=True)
class RobMessage:
    """One controller datagram. Axis angles in rad (controller axis angle = model joint angle)."""

    ipoc: int  #: the controller's cycle counter, echoed in the reply
    q_actual: np.ndarray  #: AIPos, actual axis angles (rad)
    #: ASPos, axis set points (rad); None when the RSI configuration does not send it
    q_setpoint: np.ndarray | None
    #: Delay D, late replies counted by the controller (consecutive or cumulative, by controller)
    delay: int = 0
    X_actual: CartesianPose | None = None  #: RIst, Cartesian actual of the flange/tool
    X_setpoint: CartesianPose | None = None  #: RSol, Cartesian set point
    robot_type: str = "KUKA"  #: the value of the root's type attribute
    type_attribute: str = "Type"  #: its spelling, "Type" or "TYPE"


@dataclass(frozen=True)
class SenMessage:
    """One reply to the controller: absolute axis corrections (rad) and an optional Stop flag."""

    ipoc: int  #: IPOC of the <Rob> datagram being answered
    correction: np.ndarray  #: AK A1..A6 (rad): commanded angle minus the set point at RSI start
    stop: bool | None = None  #: Stop element; None leaves it out of the datagram
    sen_type: str = "ImFree"  #: the Type attribute of <Sen>, must match the controller config


def _parse_root(data: bytes, root_tag: str) -> ET.Element:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise RsiMessageError("malformed", f"expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) > MAX_DATAGRAM_BYTES:
        raise RsiMessageError(
            "oversized", f"{len(data)} bytes exceeds the {MAX_DATAGRAM_BYTES}-byte limit"
        )
    if not data.strip():
        raise RsiMessageError("malformed", "empty datagram")
    try:
        data.decode("ascii")
    except UnicodeDecodeError as err:
        raise RsiMessageError("encoding", f"non-ASCII byte at offset {err.start}") from None
    body = _XML_DECLARATION.sub(b"", data, count=1)
    if b"<!" in body or b"<?" in body:
        raise RsiMessageError(
            "forbidden_markup", "DOCTYPE, ENTITY, comments, CDATA and PIs are refused"
        )
    if b"&" in body and _REFERENCE_IN_READ_FIELD.search(body):
        raise RsiMessageError(
            "forbidden_markup", "a character reference in a field the driver reads"
        )
    try:
        root = ET.fromstring(body)
    except ET.ParseError as err:
        raise RsiMessageError("malformed", f"not well-formed XML ({err})") from None
    if root.tag != root_tag:
        raise RsiMessageError("bad_root", f"root element <{root.tag}>, expected <{root_tag}>")
    return root


def _finite(text: str | None, what: str) -> float:
    if text is None:
        raise RsiMessageError("missing_field", f"{what} is missing")
    try:
        value = float(text)
    except ValueError:
        raise RsiMessageError("bad_number", f"{what}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise RsiMessageError("non_finite", f"{what}={text!r} is not finite")
    return value


def _integer(text: str | None, what: str, empty_is_zero: bool = False) -> int:
    if empty_is_zero and text is not None and not text.strip():
        return 0
    if text is None or not _INTEGER.match(text):
        raise RsiMessageError("bad_number", f"{what}={text!r} is not a non-negative integer")
    return int(text)


def _single(root: ET.Element, tag: str, required: bool) -> ET.Element | None:
    found = root.findall(tag)
    if len(found) > 1:
        raise RsiMessageError("duplicate_field", f"<{tag}> appears {len(found)} times")
    if not found:
        if required:
            raise RsiMessageError("missing_field", f"<{tag}> is missing")
        return None
    return found[0]


def _values(elem: ET.Element, names: tuple[str, ...]) -> list[float]:
    """The attributes ``names`` of ``elem`` as finite floats, in that order; nothing else."""
    attrib = elem.attrib
    if len(attrib) == len(names):  # the usual case, in one go; anything odd is checked below
        try:
            values = [float(attrib[name]) for name in names]
        except (KeyError, ValueError):
            values = None
        if values is not None and all(map(math.isfinite, values)):
            return values
    if len(attrib) > len(names) or not attrib.keys() <= set(names):
        extra = sorted(set(attrib) - set(names))
        raise RsiMessageError("bad_attributes", f"<{elem.tag}> has unexpected {extra}")
    values = []
    for name in names:
        text = attrib.get(name)
        try:
            value = float(text)  # TypeError for None
        except (TypeError, ValueError):
            value = _finite(text, f"{elem.tag}.{name}")  # raises with the right reason
        if not math.isfinite(value):
            _finite(text, f"{elem.tag}.{name}")
        values.append(value)
    return values


def _attributes(elem: ET.Element, names: tuple[str, ...]) -> np.ndarray:
    return np.array(_values(elem, names))


def _axes_rad(root: ET.Element, tag: str, required: bool = True) -> np.ndarray | None:
    elem = _single(root, tag, required=required)
    if elem is None:
        return None
    return np.deg2rad(_attributes(elem, AXIS_NAMES))


def _fields(root: ET.Element, tags: frozenset[str]) -> dict[str, ET.Element]:
    """The children of ``root`` whose tag is in ``tags``, each at most once (one pass)."""
    found: dict[str, ET.Element] = {}
    for child in root:
        tag = child.tag
        if tag in tags:
            if tag in found:
                count = len(root.findall(tag))
                raise RsiMessageError("duplicate_field", f"<{tag}> appears {count} times")
            found[tag] = child
    return found


def _axes(elem: ET.Element | None) -> np.ndarray | None:
    if elem is None:
        return None
    return np.array([math.radians(v) for v in _values(elem, AXIS_NAMES)])


def _pose(elem: ET.Element | None, build: bool = True) -> CartesianPose | None:
    if elem is None:
        return None
    x, y, z, a, b, c = _values(elem, CARTESIAN_NAMES)
    if not build:
        return None
    p = np.array([x / 1000.0, y / 1000.0, z / 1000.0])
    return CartesianPose(p=p, abc=np.array([math.radians(a), math.radians(b), math.radians(c)]))


def _ipoc(root: ET.Element) -> int:
    return _ipoc_of(_single(root, "IPOC", required=True))


def _ipoc_of(elem: ET.Element | None) -> int:
    if elem is None:
        raise RsiMessageError("missing_field", "<IPOC> is missing")
    if len(elem):
        raise RsiMessageError("malformed", "<IPOC> must hold only a number")
    return _integer(elem.text, "IPOC")


def _type_attribute(root: ET.Element) -> tuple[str, str]:
    """(value, spelling) of the root's type attribute, spelled ``Type`` or ``TYPE``."""
    found = [name for name in TYPE_ATTRIBUTES if name in root.attrib]
    if len(found) != 1:
        raise RsiMessageError(
            "bad_attributes", f"<{root.tag}> needs exactly one of Type / TYPE, has {found}"
        )
    value = root.attrib[found[0]]
    if not 0 < len(value) <= 64:
        raise RsiMessageError("bad_attributes", f"<{root.tag}> {found[0]}={value!r} is invalid")
    return value, found[0]


def parse_rob(data: bytes, poses: bool = True) -> RobMessage:
    """Parse a controller ``<Rob>`` datagram strictly; raise :class:`RsiMessageError` if unusable.

    Required: ``AIPos`` and ``IPOC``. Optional: ``ASPos`` (None when absent), ``RIst``,
    ``RSol``, ``Delay`` (0 when absent or ``D=""``). A present field must be complete and finite.
    With ``poses=False`` RIst and RSol are checked but not returned (``X_actual`` and
    ``X_setpoint`` are None): the driver does not use them.
    """
    root = _parse_root(data, "Rob")
    robot_type, spelling = _type_attribute(root)
    fields = _fields(root, _ROB_FIELDS)
    delay_elem = fields.get("Delay")
    delay = 0
    if delay_elem is not None:
        if len(delay_elem.attrib) != 1 or "D" not in delay_elem.attrib:
            raise RsiMessageError("bad_attributes", "<Delay> must carry exactly D")
        delay = _integer(delay_elem.attrib["D"], "Delay.D", empty_is_zero=True)
    if "AIPos" not in fields:
        raise RsiMessageError("missing_field", "<AIPos> is missing")
    return RobMessage(
        ipoc=_ipoc_of(fields.get("IPOC")),
        q_actual=_axes(fields["AIPos"]),
        q_setpoint=_axes(fields.get("ASPos")),
        delay=delay,
        X_actual=_pose(fields.get("RIst"), poses),
        X_setpoint=_pose(fields.get("RSol"), poses),
        robot_type=robot_type,
        type_attribute=spelling,
    )


_ROB_FIELDS = frozenset(("AIPos", "ASPos", "RIst", "RSol", "Delay", "IPOC"))


def parse_sen(data: bytes) -> SenMessage:
    """Parse a PC ``<Sen>`` reply strictly (used by the controller emulator)."""
    root = _parse_root(data, "Sen")
    sen_type, _ = _type_attribute(root)
    correction = _axes_rad(root, "AK")
    stop_elem = _single(root, "Stop", required=False)
    stop = None
    if stop_elem is not None:
        text = (stop_elem.text or "").strip()
        if text not in ("0", "1"):
            raise RsiMessageError("bad_number", f"Stop={text!r} must be 0 or 1")
        stop = text == "1"
    return SenMessage(ipoc=_ipoc(root), correction=correction, stop=stop, sen_type=sen_type)


def _format_axes(tag: str, values_deg: np.ndarray, digits: int) -> str:
    attrs = " ".join(f'{n}="{v:.{digits}f}"' for n, v in zip(AXIS_NAMES, values_deg, strict=True))
    return f"<{tag} {attrs}/>"


def _check_vector(name: str, value: np.ndarray) -> np.ndarray:
    value = np.asarray(value, dtype=float)
    if value.shape != (6,) or not np.isfinite(value).all():
        raise ValueError(f"{name} must be 6 finite numbers, got {value!r}")
    return value


_SEN_FORMAT = (
    '<Sen Type="%s"><AK A1="%.4f" A2="%.4f" A3="%.4f" A4="%.4f" A5="%.4f" A6="%.4f"/>'
    "%s<IPOC>%d</IPOC></Sen>"
)
_STOP = {None: "", False: "<Stop>0</Stop>", True: "<Stop>1</Stop>"}


def build_sen(message: SenMessage) -> bytes:
    """The ``<Sen>`` datagram for ``message`` (corrections written in degrees, 4 decimals):
    one format string, the reply loop's only formatting work."""
    correction = _check_vector("correction", message.correction)
    if not _TYPE_NAME.match(message.sen_type):
        raise ValueError(f"invalid Sen Type {message.sen_type!r}")
    if message.ipoc < 0:
        raise ValueError("IPOC must be non-negative")
    stop = _STOP[None if message.stop is None else bool(message.stop)]
    values = tuple(np.rad2deg(correction).tolist())
    return (_SEN_FORMAT % (message.sen_type, *values, stop, int(message.ipoc))).encode("ascii")


def build_rob(message: RobMessage) -> bytes:
    """The ``<Rob>`` datagram for ``message`` (used by the controller emulator); ASPos is left
    out when ``q_setpoint`` is None, the type attribute spelled as ``type_attribute``."""
    if message.type_attribute not in TYPE_ATTRIBUTES:
        raise ValueError(f"type_attribute must be one of {TYPE_ATTRIBUTES}")
    parts = [f'<Rob {message.type_attribute}="{message.robot_type}">']
    for tag, pose in (("RIst", message.X_actual), ("RSol", message.X_setpoint)):
        if pose is not None:
            values = np.concatenate([np.asarray(pose.p) * 1000.0, np.rad2deg(pose.abc)])
            attrs = " ".join(f'{n}="{v:.4f}"' for n, v in zip(CARTESIAN_NAMES, values, strict=True))
            parts.append(f"<{tag} {attrs}/>")
    parts.append(_format_axes("AIPos", np.rad2deg(_check_vector("q_actual", message.q_actual)), 4))
    if message.q_setpoint is not None:
        q_sp = _check_vector("q_setpoint", message.q_setpoint)
        parts.append(_format_axes("ASPos", np.rad2deg(q_sp), 4))
    parts.append(f'<Delay D="{int(message.delay)}"/><IPOC>{int(message.ipoc)}</IPOC></Rob>')
    return "".join(parts).encode("ascii")
