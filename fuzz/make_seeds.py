#!/usr/bin/env python3
"""Small DICOM seeds for the fuzz targets, made at run time (scripts/fuzz.sh) so that
no shared data is copied into the repository (docs/fuzzing.md):

  make_seeds.py xa SRC.dcm OUT.dcm        the run's own header (angles, distances,
                                          shutter, GE private tags...) with 16x16 native
                                          pixels, 2 frames: fast to execute, every tag kept
  make_seeds.py xa-jpeg SRC.dcm OUT.dcm   the header with the first JPEG frame only
  make_seeds.py series OUT                a 2-slice 4x4 CT series (one fuzz input: the
                                          files joined by CARMD-NEXT-FILE) and its slice
  make_seeds.py dataset SRC.dcm OUT       SRC's data set without meta header, prefixed by
                                          the fuzz_pacs_received transfer-syntax byte (1:
                                          explicit VR little endian)
Explicit VR little endian sources only (the shared files are)."""
import struct
import sys

LONG_VRS = {b"OB", b"OD", b"OF", b"OL", b"OV", b"OW", b"SQ", b"UC", b"UN", b"UR", b"UT", b"SV", b"UV"}
UNDEF = 0xFFFFFFFF


def skip_undefined(buf, pos):
    """Position after the delimiter that ends an undefined-length value at pos."""
    depth = 0
    while pos + 8 <= len(buf):
        group, elem = struct.unpack_from("<HH", buf, pos)
        if group == 0xFFFE:
            length = struct.unpack_from("<I", buf, pos + 4)[0]
            pos += 8
            if elem == 0xE0DD:  # sequence delimiter
                if depth == 0:
                    return pos
                depth -= 1
            elif elem == 0xE00D:  # item delimiter
                pass
            elif elem == 0xE000 and length != UNDEF:
                # item of known length: skip it whole (encapsulated fragments too)
                pos += length
            continue
        _, pos, vr, length = header(buf, pos)
        if length == UNDEF:
            depth += 1
        else:
            pos += length
    return len(buf)


def header(buf, pos):
    tag = struct.unpack_from("<HH", buf, pos)
    vr = bytes(buf[pos + 4:pos + 6])
    if vr in LONG_VRS:
        length = struct.unpack_from("<I", buf, pos + 8)[0]
        return tag, pos + 12, vr, length
    length = struct.unpack_from("<H", buf, pos + 6)[0]
    return tag, pos + 8, vr, length


def elements(buf, pos, end):
    """Top-level (tag, vr, raw element bytes, value start, value end) from pos to end."""
    out = []
    while pos + 8 <= end:
        start = pos
        tag, vpos, vr, length = header(buf, pos)
        if length == UNDEF:
            pos = skip_undefined(buf, vpos)
            out.append((tag, vr, bytes(buf[start:pos]), vpos, pos))
        else:
            pos = vpos + length
            out.append((tag, vr, bytes(buf[start:pos]), vpos, pos))
    return out


def element(tag, vr, value):
    if len(value) % 2:
        value += b"\0" if vr in (b"UI", b"OB") else b" "
    if vr in LONG_VRS:
        return struct.pack("<HH", *tag) + vr + b"\0\0" + struct.pack("<I", len(value)) + value
    return struct.pack("<HH", *tag) + vr + struct.pack("<H", len(value)) + value


def read(path):
    buf = open(path, "rb").read()
    assert buf[128:132] == b"DICM", path + ": no DICM preamble"
    tag, vpos, vr, length = header(buf, 132)
    assert tag == (2, 0)
    meta_end = vpos + struct.unpack_from("<I", buf, vpos)[0] + 4
    meta = elements(buf, 132, meta_end)
    data = elements(buf, meta_end, len(buf))
    return buf, meta, data


def meta_bytes(meta, xfer):
    body = b""
    for tag, vr, raw, _, _ in meta:
        if tag == (2, 0):
            continue
        body += element(tag, vr, xfer) if tag == (2, 0x10) else raw
    return b"\0" * 128 + b"DICM" + element((2, 0), b"UL", struct.pack("<I", len(body))) + body


def xa(src, out, jpeg):
    buf, meta, data = read(src)
    frames = 1 if jpeg else 2
    body = b""
    for tag, vr, raw, vs, ve in data:
        if tag == (0x28, 0x08):
            raw = element(tag, vr, str(frames).encode())
        elif tag == (0x18, 0x1065):  # Frame Time Vector: one per frame
            raw = element(tag, vr, b"\\".join(bytes(buf[vs:ve]).split(b"\\")[:frames]).strip())
        elif tag in ((0x28, 0x10), (0x28, 0x11)) and not jpeg:
            raw = element(tag, vr, struct.pack("<H", 16))
        elif tag == (0x7FE0, 0x10):
            if jpeg:  # the basic offset table emptied, then the first fragment
                pos = vs
                items = []
                while pos + 8 <= ve:
                    g, e, n = struct.unpack_from("<HHI", buf, pos)
                    if (g, e) != (0xFFFE, 0xE000):
                        break
                    items.append(bytes(buf[pos + 8:pos + 8 + n]))
                    pos += 8 + n
                value = (struct.pack("<HHI", 0xFFFE, 0xE000, 0) + struct.pack("<HHI", 0xFFFE, 0xE000, len(items[1])) +
                         items[1] + struct.pack("<HHI", 0xFFFE, 0xE0DD, 0))
                raw = struct.pack("<HH", *tag) + b"OB\0\0" + struct.pack("<I", UNDEF) + value
            else:
                raw = element(tag, b"OB", bytes((i * 7) & 0xFF for i in range(16 * 16 * frames)))
        body += raw
    xfer = bytes(meta_value(buf, meta, (2, 0x10))) if jpeg else b"1.2.840.10008.1.2.1\0"
    open(out, "wb").write(meta_bytes(meta, xfer) + body)


def meta_value(buf, meta, tag):
    for t, _, _, vs, ve in meta:
        if t == tag:
            return buf[vs:ve]
    return b""


def ct_slice(z, instance):
    e = []
    e.append(element((8, 0x16), b"UI", b"1.2.840.10008.5.1.4.1.1.2\0"))
    e.append(element((8, 0x18), b"UI", b"1.2.3.4.%d\0" % instance))
    e.append(element((8, 0x60), b"CS", b"CT"))
    e.append(element((0x20, 0x0E), b"UI", b"1.2.3.4.100\0"))
    e.append(element((0x20, 0x13), b"IS", b"%d" % instance))
    e.append(element((0x20, 0x32), b"DS", b"-1\\-2\\%g" % z))
    e.append(element((0x20, 0x37), b"DS", b"1\\0\\0\\0\\1\\0"))
    e.append(element((0x28, 0x02), b"US", struct.pack("<H", 1)))
    e.append(element((0x28, 0x04), b"CS", b"MONOCHROME2"))
    e.append(element((0x28, 0x10), b"US", struct.pack("<H", 4)))
    e.append(element((0x28, 0x11), b"US", struct.pack("<H", 4)))
    e.append(element((0x28, 0x30), b"DS", b"0.5\\0.5"))
    e.append(element((0x28, 0x100), b"US", struct.pack("<H", 16)))
    e.append(element((0x28, 0x101), b"US", struct.pack("<H", 12)))
    e.append(element((0x28, 0x102), b"US", struct.pack("<H", 11)))
    e.append(element((0x28, 0x103), b"US", struct.pack("<H", 0)))
    e.append(element((0x28, 0x1052), b"DS", b"-1024"))
    e.append(element((0x28, 0x1053), b"DS", b"1"))
    e.append(element((0x7FE0, 0x10), b"OW", struct.pack("<16H", *[i * 100 + instance for i in range(16)])))
    meta = [((2, 1), b"OB", element((2, 1), b"OB", b"\0\1"), 0, 0),
            ((2, 2), b"UI", element((2, 2), b"UI", b"1.2.840.10008.5.1.4.1.1.2\0"), 0, 0),
            ((2, 3), b"UI", element((2, 3), b"UI", b"1.2.3.4.%d\0" % instance), 0, 0),
            ((2, 0x10), b"UI", b"", 0, 0)]
    return meta_bytes(meta, b"1.2.840.10008.1.2.1\0") + b"".join(e)


def main():
    mode = sys.argv[1]
    if mode in ("xa", "xa-jpeg"):
        xa(sys.argv[2], sys.argv[3], mode == "xa-jpeg")
    elif mode == "series":
        out = sys.argv[2]
        open(out + ".series", "wb").write(ct_slice(0.0, 1) + b"CARMD-NEXT-FILE" + ct_slice(1.5, 2))
        open(out + ".slice", "wb").write(ct_slice(0.0, 1))
    elif mode == "dataset":
        buf, meta, data = read(sys.argv[2])
        body = b"".join(raw for tag, _, raw, _, _ in data if tag != (0x7FE0, 0x10))
        open(sys.argv[3], "wb").write(b"\1" + body)
    else:
        sys.exit("usage: make_seeds.py xa|xa-jpeg SRC OUT | series OUT | dataset SRC OUT")


if __name__ == "__main__":
    main()
