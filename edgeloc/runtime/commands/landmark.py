"""edgeloc landmark encode|decode|sheet: make and read the self-contained ceiling codes."""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

HELP = "encode a pose into a landmark payload, decode one, or write a print-ready sheet"

POSE_ARGS = ("x", "y", "z", "roll", "pitch", "yaw")


def _add_pose(p: argparse.ArgumentParser, optional: bool = False) -> None:
    for name in POSE_ARGS:
        unit = "m" if name in "xyz" else "deg"
        p.add_argument(
            name.upper(),
            type=float,
            nargs="?" if optional else None,
            help=f"{name} [{unit}]",
        )


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    enc = sub.add_parser("encode", help="pose (metres, degrees) -> 17-digit payload")
    _add_pose(enc)
    enc.add_argument("--dashes", action="store_true", help="print as XXXX-YYYY-ZZZZ-AAAAA")
    dec = sub.add_parser("decode", help="payload -> pose")
    dec.add_argument("payload", metavar="PAYLOAD")
    dec.add_argument("--json", action="store_true", help="print JSON")
    sheet = sub.add_parser(
        "sheet",
        help="write a print-ready sheet (.svg, .pdf or .png by the suffix of -o)",
        description="Write a print-ready landmark sheet. Print at 100 %% and check the "
        "10 cm scale bar with a ruler.",
    )
    _add_pose(sheet, optional=True)
    sheet.add_argument("--size-cm", type=float, default=21.0, help="symbol width (default 21)")
    sheet.add_argument(
        "-o", "--output", required=True, help="FILE.{svg,pdf,png}, or DIR with --batch"
    )
    sheet.add_argument("--dpi", type=int, default=300, help="PNG resolution (default 300)")
    sheet.add_argument(
        "--batch",
        metavar="FILE.csv",
        help="one sheet per row: x,y,z,roll,pitch,yaw[,size_cm] (header row allowed)",
    )
    sheet.add_argument(
        "--format", choices=("svg", "pdf", "png"), default="pdf", help="format with --batch"
    )


def run(args: argparse.Namespace) -> int:
    from edgeloc.core.landmark import decode_payload, encode_payload

    if args.action == "encode":
        pose = _pose_from_args(args)
        payload = encode_payload(*pose)
        print(_dashed(payload) if args.dashes else payload)
        return 0
    if args.action == "decode":
        lm = decode_payload(args.payload)
        if args.json:
            import json

            out = {"payload": lm.digits, "x": lm.x, "y": lm.y, "z": lm.z}
            out |= {k: math.degrees(getattr(lm, k)) for k in ("roll", "pitch", "yaw")}
            print(json.dumps(out))
        else:
            print(
                f"x {lm.x:.1f} m  y {lm.y:.1f} m  z {lm.z:.1f} m  roll {math.degrees(lm.roll):.0f}"
                f"  pitch {math.degrees(lm.pitch):.0f}  yaw {math.degrees(lm.yaw):.0f} deg"
            )
        return 0
    return _sheet(args)


def _pose_from_args(args: argparse.Namespace) -> tuple[float, ...]:
    x, y, z, roll, pitch, yaw = (getattr(args, n.upper()) for n in POSE_ARGS)
    return (x, y, z, math.radians(roll), math.radians(pitch), math.radians(yaw))


def _dashed(p: str) -> str:
    return f"{p[0:4]}-{p[4:8]}-{p[8:12]}-{p[12:]}"


def _sheet(args: argparse.Namespace) -> int:
    from edgeloc.core.landmark import encode_payload
    from edgeloc.errors import EdgelocError
    from edgeloc.runtime.sheet import write_sheet

    if args.batch is None:
        if any(getattr(args, n.upper()) is None for n in POSE_ARGS):
            raise EdgelocError("sheet needs X Y Z ROLL PITCH YAW, or --batch FILE.csv")
        payload = encode_payload(*_pose_from_args(args))
        lay = write_sheet(payload, args.output, args.size_cm, args.dpi)
        print(f"{args.output}: {_dashed(payload)} on {lay.page}, {args.size_cm:g} cm code")
        return 0
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    for lineno, row in _csv_rows(Path(args.batch)):
        try:
            values = [float(v) for v in row[:6]]
            size = float(row[6]) if len(row) > 6 and row[6].strip() else args.size_cm
        except ValueError as exc:
            raise EdgelocError(f"{args.batch}:{lineno}: not a number ({exc})") from exc
        x, y, z, roll, pitch, yaw = values
        payload = encode_payload(
            x, y, z, math.radians(roll), math.radians(pitch), math.radians(yaw)
        )
        path = out_dir / f"landmark-{lineno:03d}-{payload}.{args.format}"
        write_sheet(payload, path, size, args.dpi)
        print(f"{path}: {_dashed(payload)}")
    return 0


def _csv_rows(path: Path) -> list[tuple[int, list[str]]]:
    from edgeloc.errors import EdgelocError

    try:
        text = path.read_text()
    except OSError as exc:
        raise EdgelocError(f"{path}: cannot read ({exc.strerror})") from exc
    rows = []
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        if lineno == 1 and not _is_number(row[0]):
            continue  # header
        if len(row) < 6:
            raise EdgelocError(f"{path}:{lineno}: expected x,y,z,roll,pitch,yaw[,size_cm]")
        rows.append((lineno, row))
    if not rows:
        raise EdgelocError(f"{path}: no landmark rows")
    return rows


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True
