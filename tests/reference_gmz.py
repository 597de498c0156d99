"""An independent reader of ``.gmz`` version 2, written from docs/mesh-format.md.

Plain Python loops and ``struct`` (zstandard for the frame): no code shared
with gradmesh.formats.gmz or its numba kernel, so the tests can check that the file
means what the encoder's own quantised mesh says, value for value.  It does
no validation beyond what it needs to read.
"""

import math
import struct

import numpy as np
import zstandard


class Cursor:
    def __init__(self, data):
        self.data, self.pos = data, 0

    def get(self, fmt):
        s = struct.Struct("<" + fmt)
        out = s.unpack_from(self.data, self.pos)
        self.pos += s.size
        return out

    def words(self):
        """A stream's unsigned values: width, count, then byte planes."""
        width, count = self.get("BI")
        planes = self.data[self.pos:self.pos + width * count]
        self.pos += width * count
        return [sum(planes[b * count + i] << (8 * b) for b in range(width))
                for i in range(count)]

    def stream(self, signed):
        return [(u >> 1) ^ -(u & 1) if signed else u for u in self.words()]

    def floats(self):
        return [struct.unpack("<d", struct.pack("<Q", u))[0] for u in self.words()]


def read(data):
    """``dict`` with width, height, channels, interpolant, positions, colors, gradients, faces."""
    assert data[:8] == b"\x89GMZ\r\n\x1a\n"
    version, flags, raw_size, comp_size = struct.unpack_from("<HHII", data, 8)
    assert version == 2 and flags == 0
    raw = zstandard.ZstdDecompressor().decompress(data[20:20 + comp_size],
                                                  max_output_size=raw_size)
    c = Cursor(raw)
    width, height, n, n_faces, k, interp = c.get("IIIIBB")
    channels = []
    for _ in range(k):
        (length,) = c.get("B")
        channels.append(raw[c.pos:c.pos + length].decode())
        c.pos += length
    sections = {}
    while True:
        (tag,) = c.get("B")
        if tag == 0:
            break
        (size,) = c.get("I")
        sections[tag] = Cursor(raw[c.pos:c.pos + size])
        c.pos += size
    assert c.pos == len(raw)

    # Faces: loop lengths; first node of a loop relative to the previous
    # loop's first node, others relative to their predecessor.
    s = sections[1]
    lengths = s.stream(False)
    deltas = s.stream(True)
    faces, at, first = [], 0, 0
    for length in lengths:
        loop = [first + deltas[at]]
        first = loop[0]
        for t in range(1, length):
            loop.append(loop[-1] + deltas[at + t])
        at += length
        faces.append(loop)

    s = sections[2]
    (mode,) = s.get("B")
    if mode == 1:
        flat = s.floats()
        positions = [[flat[2 * i], flat[2 * i + 1]] for i in range(n)]
    else:
        (bits,) = s.get("B")
        positions = [[0.0, 0.0] for _ in range(n)]
        for axis, size in ((0, width), (1, height)):
            (div,) = s.get("I")
            steps, extra, offsets = s.stream(True), s.stream(False), s.stream(True)
            j = 0
            for i in range(n):
                j += steps[i]
                positions[i][axis] = (size * float(j)) / div + offsets[i] * math.ldexp(
                    1.0, -(bits + extra[i]))

    s = sections[3]
    (mode,) = s.get("B")
    if mode == 1:
        cf, gf = s.floats(), s.floats()
        colors = [cf[i * k:(i + 1) * k] for i in range(n)]
        gradients = [[gf[(i * k + ch) * 2:(i * k + ch) * 2 + 2] for ch in range(k)]
                     for i in range(n)]
    else:
        step, gbase = s.get("dd")
        expo, e = [], 0
        for d in s.stream(True):
            e += d
            expo.append(e)

        def channels_of(length):
            refs = list(raw_refs(s, k))
            flat = s.stream(True)   # channel-major: flat[(ch * length + a) * n + i]
            out = [[[flat[(ch * length + a) * n + i] for a in range(length)] for ch in range(k)]
                   for i in range(n)]
            for i in range(n):
                for ch in range(k):
                    if refs[ch] != 255:
                        for a in range(length):
                            out[i][ch][a] += out[i][refs[ch]][a]
            return out

        gcodes = channels_of(2)
        gradients = [[[gcodes[i][ch][a] * (gbase * math.ldexp(1.0, expo[i])) for a in range(2)]
                      for ch in range(k)] for i in range(n)]
        res = channels_of(1)
        parents = [set() for _ in range(n)]
        for loop in faces:
            for t, a in enumerate(loop):
                b = loop[(t + 1) % len(loop)]
                parents[max(a, b)].add(min(a, b))
        codes = [[0] * k for _ in range(n)]
        for i in range(n):
            ps = sorted(parents[i])
            for ch in range(k):
                pred = 0
                if ps:
                    acc = 0.0
                    for j in ps:
                        gj, gi = gradients[j][ch], gradients[i][ch]
                        acc += (codes[j][ch] * step
                                + 0.125 * ((gj[0] + gi[0]) * (positions[i][0] - positions[j][0])
                                           + (gj[1] + gi[1]) * (positions[i][1] - positions[j][1])))
                    pred = math.floor(acc / len(ps) / step + 0.5)
                codes[i][ch] = res[i][ch][0] + pred
        colors = [[codes[i][ch] * step for ch in range(k)] for i in range(n)]
    return dict(width=width, height=height, channels=channels,
                interpolant=("cmv", "mv", "wachspress")[interp],
                positions=np.array(positions, float), colors=np.array(colors, float),
                gradients=np.array(gradients, float), faces=faces)


def raw_refs(s, k):
    out = s.data[s.pos:s.pos + k]
    s.pos += k
    return out
