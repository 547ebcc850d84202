"""Read a Meshcat ``StaticHtml`` file back: its embedded commands (msgpack, base64 data URLs)
and the animation they carry, so tests can check what a recording shows.

A small msgpack decoder (the subset Meshcat writes: maps, arrays, strings, binaries, numbers,
ext for typed arrays) keeps the test free of another dependency.
"""

from __future__ import annotations

import base64
import re
import struct

DATA_URL = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)')


class _Reader:
    def __init__(self, data: bytes) -> None:
        self.data, self.i = data, 0

    def take(self, n: int) -> bytes:
        out = self.data[self.i : self.i + n]
        if len(out) != n:
            raise ValueError("truncated msgpack")
        self.i += n
        return out

    def unpack(self, fmt: str):
        return struct.unpack(">" + fmt, self.take(struct.calcsize(">" + fmt)))[0]

    def value(self):
        b = self.take(1)[0]
        if b <= 0x7F:
            return b
        if b >= 0xE0:
            return b - 0x100
        if 0x80 <= b <= 0x8F:
            return self._map(b & 0x0F)
        if 0x90 <= b <= 0x9F:
            return [self.value() for _ in range(b & 0x0F)]
        if 0xA0 <= b <= 0xBF:
            return self.take(b & 0x1F).decode()
        simple = {0xC0: None, 0xC2: False, 0xC3: True}
        if b in simple:
            return simple[b]
        sizes = {0xC4: "B", 0xC5: "H", 0xC6: "I", 0xD9: "B", 0xDA: "H", 0xDB: "I"}
        if b in (0xC4, 0xC5, 0xC6):
            return self.take(self.unpack(sizes[b]))
        if b in (0xD9, 0xDA, 0xDB):
            return self.take(self.unpack(sizes[b])).decode()
        numbers = {
            0xCA: "f", 0xCB: "d", 0xCC: "B", 0xCD: "H", 0xCE: "I", 0xCF: "Q",
            0xD0: "b", 0xD1: "h", 0xD2: "i", 0xD3: "q",
        }  # fmt: skip
        if b in numbers:
            return self.unpack(numbers[b])
        if b in (0xDC, 0xDD):
            return [self.value() for _ in range(self.unpack("H" if b == 0xDC else "I"))]
        if b in (0xDE, 0xDF):
            return self._map(self.unpack("H" if b == 0xDE else "I"))
        fixext = {0xD4: 1, 0xD5: 2, 0xD6: 4, 0xD7: 8, 0xD8: 16}
        if b in fixext:
            code = self.unpack("b")
            return ("ext", code, self.take(fixext[b]))
        if b in (0xC7, 0xC8, 0xC9):
            n = self.unpack({0xC7: "B", 0xC8: "H", 0xC9: "I"}[b])
            code = self.unpack("b")
            return ("ext", code, self.take(n))
        raise ValueError(f"msgpack byte 0x{b:02x} not supported")

    def _map(self, n: int) -> dict:
        out = {}
        for _ in range(n):
            key = self.value()
            out[key] = self.value()
        return out


def commands(page: str) -> list[dict]:
    """The Meshcat commands embedded in a StaticHtml page, in order."""
    return [_Reader(base64.b64decode(m)).value() for m in DATA_URL.findall(page)]


def animation(page: str) -> dict[str, dict[str, list[tuple[float, object]]]]:
    """The recording: path -> property ("position", "quaternion", "visible", ...) ->
    [(time in s, value)], from the page's last ``set_animation`` command."""
    anims = [c for c in commands(page) if c.get("type") == "set_animation"]
    if not anims:
        return {}
    out: dict[str, dict[str, list[tuple[float, object]]]] = {}
    for entry in anims[-1]["animations"]:
        clip = entry["clip"]
        fps = float(clip["fps"])
        tracks = out.setdefault(entry["path"], {})
        for track in clip["tracks"]:
            name = track["name"].lstrip(".")
            tracks[name] = [(k["time"] / fps, k["value"]) for k in track["keys"]]
    return out


def object_paths(page: str) -> list[str]:
    """Paths of the objects the page sets (``set_object`` commands)."""
    return [c["path"] for c in commands(page) if c.get("type") == "set_object"]
