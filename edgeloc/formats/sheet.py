"""Print-ready landmark sheets (SVG, PDF, PNG), and the site's table of installed codes.

:func:`layout_sheet` lays out one sheet in millimetres: the QR code at its exact physical size
(``size_cm`` without the quiet zone), the payload and pose in words, an arrow along the
landmark's +x axis and a 10 cm scale bar, on the smallest ISO A page that fits;
:func:`write_sheet` writes it. Layout and printing: docs/landmark-format.md §Sheets.
:func:`read_landmark_table` reads the CSV ``edgeloc landmark sheet --batch`` prints from
(``x,y,z,roll,pitch,yaw[,size_cm]``, metres and degrees, a header row and ``#`` comments
allowed), which is also the landmark registry (docs/landmark-security.md §Registry); a bad
row raises :class:`~edgeloc.errors.ConfigError` naming the file and line.
"""

from __future__ import annotations

import csv
import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edgeloc.core.landmark import decode_payload, qr_modules
from edgeloc.errors import ConfigError, EdgelocError

QUIET_MODULES = 4
SCALE_BAR_MM = 100.0
MARGIN_MM = 10.0
TEXT_BLOCK_MM = 70.0  # arrow, two text lines and the scale bar under the code
ISO_A = {"A4": (210.0, 297.0), "A3": (297.0, 420.0), "A2": (420.0, 594.0), "A1": (594.0, 841.0)}


@dataclass(frozen=True)
class Rect:
    x: float
    y: float
    w: float
    h: float


@dataclass(frozen=True)
class Text:
    x: float
    y: float  # baseline
    size: float  # cap height-ish, mm
    text: str


@dataclass(frozen=True)
class Layout:
    """Everything on the sheet, in mm from the top-left corner of the page."""

    page: str
    width: float
    height: float
    dark: tuple[Rect, ...]  # QR modules (merged horizontal runs), arrow shaft, scale bar
    polygons: tuple[tuple[tuple[float, float], ...], ...]  # arrow head
    texts: tuple[Text, ...]
    code_box: Rect  # the symbol itself, without quiet zone


def layout_sheet(payload: str, size_cm: float = 21.0, site_key: bytes | None = None) -> Layout:
    """Lay out the sheet for ``payload`` with a symbol ``size_cm`` wide (a signed payload
    is verified with ``site_key`` first)."""
    pose = decode_payload(payload, site_key)
    if not math.isfinite(size_cm) or not 2.0 <= size_cm <= 80.0:
        raise EdgelocError(f"sheet size {size_cm} cm is outside 2 ... 80 cm")
    modules = qr_modules(pose.digits, site_key)
    n = modules.shape[0]
    module = size_cm * 10.0 / n
    symbol = module * n
    quiet = module * QUIET_MODULES
    need_w = symbol + 2 * quiet
    need_h = symbol + 2 * quiet + TEXT_BLOCK_MM + MARGIN_MM
    # The quiet zone is white paper anyway, so it may run into the printer's margin.
    fits = [(name, wh) for name, wh in ISO_A.items() if need_w <= wh[0] and need_h <= wh[1]]
    if not fits:
        raise EdgelocError(f"a {size_cm} cm code does not fit on an A1 sheet")
    page, (w, h) = fits[0]
    x0 = (w - symbol) / 2.0
    y0 = max(MARGIN_MM, quiet, (h - need_h) / 2.0 + quiet)
    dark = [
        Rect(x0 + c0 * module, y0 + r * module, (c1 - c0) * module, module)
        for r, c0, c1 in _runs(modules)
    ]
    # Arrow along +x (towards the code's right edge), under the quiet zone.
    ay = y0 + symbol + quiet + 12.0
    ax0, ax1 = x0 + symbol * 0.2, x0 + symbol * 0.8
    head = min(12.0, symbol * 0.08)
    dark.append(Rect(ax0, ay - 1.0, ax1 - ax0 - head, 2.0))
    polygons = (((ax1 - head, ay - head / 2), (ax1, ay), (ax1 - head, ay + head / 2)),)
    # 10 cm scale bar with end ticks.
    sy = ay + 38.0
    sx = (w - SCALE_BAR_MM) / 2.0
    dark += [
        Rect(sx, sy, SCALE_BAR_MM, 1.0),
        Rect(sx, sy - 4.0, 0.5, 5.0),
        Rect(sx + SCALE_BAR_MM - 0.5, sy - 4.0, 0.5, 5.0),
    ]
    deg = [math.degrees(a) for a in (pose.roll, pose.pitch, pose.yaw)]
    d = pose.digits
    if pose.signed:
        shown = f"signed payload {d[0]} {d[1:6]} {d[6:11]} {d[11:16]} {d[16:26]} {d[26:]}"
        where = f"x {pose.x:.2f} m   y {pose.y:.2f} m   z {pose.z:.2f} m   "
        yaw_text = f"{deg[2]:.1f}"
    else:
        shown = f"payload {d[0:4]}-{d[4:8]}-{d[8:12]}-{d[12:]}"
        where = f"x {pose.x:.1f} m   y {pose.y:.1f} m   z {pose.z:.1f} m   "
        yaw_text = f"{deg[2]:.0f}"
    texts = (
        Text(ax0, ay - 8.0, 4.0, f"+x  (landmark heading: yaw = {yaw_text} deg in the map)"),
        Text(x0, ay + 14.0, 4.5, shown),
        Text(
            x0,
            ay + 22.0,
            4.0,
            where + f"roll {deg[0]:.0f}   pitch {deg[1]:.0f}   yaw {yaw_text} deg",
        ),
        Text(sx, sy + 8.0, 3.5, f"scale check: this bar is 10 cm; code is {size_cm:g} cm wide"),
    )
    return Layout(page, w, h, tuple(dark), polygons, texts, Rect(x0, y0, symbol, symbol))


def _runs(modules: np.ndarray) -> list[tuple[int, int, int]]:
    """Dark modules as horizontal runs ``(row, first_col, end_col)``: fewer, cleaner shapes."""
    runs = []
    padded = np.zeros((modules.shape[0], modules.shape[1] + 2), dtype=np.int8)
    padded[:, 1:-1] = modules
    edges = np.diff(padded, axis=1)
    for r in range(modules.shape[0]):  # 21 rows: layout, not a hot path
        starts = np.flatnonzero(edges[r] == 1)
        ends = np.flatnonzero(edges[r] == -1)
        runs += [(r, int(s), int(e)) for s, e in zip(starts, ends, strict=True)]
    return runs


# --------------------------------------------------------------------------- writers


def write_sheet(
    payload: str,
    path: str | Path,
    size_cm: float = 21.0,
    dpi: int = 300,
    site_key: bytes | None = None,
) -> Layout:
    """Write the sheet; the format follows the suffix (.svg, .pdf, .png)."""
    path = Path(path)
    lay = layout_sheet(payload, size_cm, site_key)
    suffix = path.suffix.lower()
    if suffix == ".svg":
        data = to_svg(lay).encode()
    elif suffix == ".pdf":
        data = to_pdf(lay)
    elif suffix == ".png":
        data = to_png(lay, dpi)
    else:
        raise EdgelocError(f"{path}: unknown sheet format {suffix!r} (use .svg, .pdf or .png)")
    try:
        path.write_bytes(data)
    except OSError as exc:
        raise EdgelocError(f"{path}: cannot write ({exc.strerror})") from exc
    return lay


def _esc_xml(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def to_svg(lay: Layout) -> str:
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{lay.width:g}mm" '
        f'height="{lay.height:g}mm" viewBox="0 0 {lay.width:g} {lay.height:g}">',
        f'<rect width="{lay.width:g}" height="{lay.height:g}" fill="#fff"/>',
        '<g fill="#000" shape-rendering="crispEdges">',
    ]
    parts += [
        f'<rect x="{r.x:.3f}" y="{r.y:.3f}" width="{r.w:.3f}" height="{r.h:.3f}"/>'
        for r in lay.dark
    ]
    parts.append("</g>")
    for poly in lay.polygons:
        pts = " ".join(f"{x:.3f},{y:.3f}" for x, y in poly)
        parts.append(f'<polygon points="{pts}" fill="#000"/>')
    parts += [
        f'<text x="{t.x:.2f}" y="{t.y:.2f}" font-family="Helvetica, Arial, sans-serif" '
        f'font-size="{t.size * 1.4:.2f}">{_esc_xml(t.text)}</text>'
        for t in lay.texts
    ]
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


MM_TO_PT = 72.0 / 25.4


def to_pdf(lay: Layout) -> bytes:
    """A one-page PDF 1.4 with vector shapes and the standard Helvetica font."""
    h = lay.height

    def pt(v: float) -> str:
        return f"{v * MM_TO_PT:.3f}"

    ops = ["1 g", f"0 0 {pt(lay.width)} {pt(lay.height)} re f", "0 g"]
    ops += [f"{pt(r.x)} {pt(h - r.y - r.h)} {pt(r.w)} {pt(r.h)} re f" for r in lay.dark]
    for poly in lay.polygons:
        (x, y), *rest = poly
        path = [f"{pt(x)} {pt(h - y)} m"] + [f"{pt(px)} {pt(h - py)} l" for px, py in rest]
        ops.append(" ".join(path) + " h f")
    for t in lay.texts:
        text = t.text.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")
        ops.append(
            f"BT /F1 {t.size * 1.4 * MM_TO_PT:.2f} Tf {pt(t.x)} {pt(h - t.y)} Td ({text}) Tj ET"
        )
    content = zlib.compress("\n".join(ops).encode("latin-1"))
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (
            f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {pt(lay.width)} {pt(lay.height)}] "
            "/Resources << /Font << /F1 5 0 R >> >> /Contents 4 0 R >>"
        ).encode(),
        b"<< /Length %d /Filter /FlateDecode >>\nstream\n" % len(content)
        + content
        + b"\nendstream",
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
    ]
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for i, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += b"%d 0 obj\n" % i + body + b"\nendobj\n"
    xref = len(out)
    out += b"xref\n0 %d\n0000000000 65535 f \n" % (len(objects) + 1)
    out += b"".join(b"%010d 00000 n \n" % off for off in offsets)
    out += b"trailer\n<< /Size %d /Root 1 0 R >>\nstartxref\n%d\n%%%%EOF\n" % (
        len(objects) + 1,
        xref,
    )
    return bytes(out)


def rasterize(lay: Layout, dpi: int = 300) -> np.ndarray:
    """The sheet as a grey uint8 image at ``dpi`` (white paper, black ink)."""
    import cv2

    if not 50 <= dpi <= 1200:
        raise EdgelocError(f"dpi {dpi} is outside 50 ... 1200")
    px = dpi / 25.4
    img = np.full((round(lay.height * px), round(lay.width * px)), 255, dtype=np.uint8)
    for r in lay.dark:
        x0, y0 = round(r.x * px), round(r.y * px)
        x1, y1 = round((r.x + r.w) * px), round((r.y + r.h) * px)
        img[y0:y1, x0:x1] = 0
    for poly in lay.polygons:
        cv2.fillPoly(img, [np.round(np.array(poly) * px).astype(np.int32)], 0, cv2.LINE_AA)
    for t in lay.texts:
        scale = t.size * px / 22.0  # Hershey simplex cap height ≈ 22 px at scale 1
        org = (round(t.x * px), round(t.y * px))
        cv2.putText(img, t.text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, 0, max(1, round(scale * 2)))
    return img


def to_png(lay: Layout, dpi: int = 300) -> bytes:
    import cv2

    img = rasterize(lay, dpi)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise EdgelocError("PNG encoding failed")
    return _png_with_dpi(buf.tobytes(), dpi)


def _png_with_dpi(png: bytes, dpi: int) -> bytes:
    """Insert a pHYs chunk so viewers and printers know the physical size."""
    ppm = round(dpi / 0.0254)
    body = b"pHYs" + ppm.to_bytes(4, "big") * 2 + b"\x01"
    chunk = (9).to_bytes(4, "big") + body + zlib.crc32(body).to_bytes(4, "big")
    ihdr_end = 8 + 4 + 4 + 13 + 4  # signature + IHDR length/type/data/crc
    return png[:ihdr_end] + chunk + png[ihdr_end:]


# --------------------------------------------------------------------------- landmark table

TABLE_COLUMNS = "x,y,z,roll,pitch,yaw[,size_cm]"


@dataclass(frozen=True)
class TableRow:
    """One installed code: the file line, its pose (m, m, m, deg, deg, deg) and size."""

    line: int
    pose: tuple[float, float, float, float, float, float]
    size_cm: float | None


def read_landmark_table(path: str | Path) -> list[TableRow]:
    """The rows of a landmark table (``TABLE_COLUMNS``); ConfigError naming file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        cause = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
        raise ConfigError(f"{path}: cannot read the landmark table ({cause})") from exc
    rows = []
    for line, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or not "".join(row).strip() or row[0].strip().startswith("#"):
            continue
        if line == 1 and not _is_number(row[0]):
            continue  # header
        rows.append(_table_row(path, line, row))
    if not rows:
        raise ConfigError(f"{path}: no landmark rows (expected {TABLE_COLUMNS})")
    return rows


def write_landmark_table(
    path: str | Path, poses: Sequence[Sequence[float]], sizes_cm: Sequence[float] = ()
) -> None:
    """Write ``poses`` (x, y, z m; roll, pitch, yaw deg) as a landmark table with a header
    (and a ``size_cm`` column when ``sizes_cm`` is given, one per pose)."""
    header = "x,y,z,roll,pitch,yaw" + (",size_cm" if sizes_cm else "")
    lines = [header]
    for k, pose in enumerate(poses):
        fields = [f"{v:.4f}" for v in pose[:3]] + [f"{v:.3f}" for v in pose[3:6]]
        if sizes_cm:
            fields.append(f"{sizes_cm[k]:g}")
        lines.append(",".join(fields))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def _table_row(path: Path, line: int, row: list[str]) -> TableRow:
    if len(row) < 6:  # columns after size_cm (a name, a note) are the site's own
        raise ConfigError(f"{path}:{line}: expected {TABLE_COLUMNS}, got {len(row)} fields")
    try:
        values = [float(v) for v in row[:6]]
        size = float(row[6]) if len(row) > 6 and row[6].strip() else None
    except ValueError as exc:
        raise ConfigError(f"{path}:{line}: not a number ({exc})") from exc
    if not all(math.isfinite(v) for v in values) or (size is not None and not size > 0):
        raise ConfigError(f"{path}:{line}: values must be finite and the size positive")
    x, y, z, roll, pitch, yaw = values
    return TableRow(line, (x, y, z, roll, pitch, yaw), size)


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True
