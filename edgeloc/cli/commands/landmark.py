"""edgeloc landmark encode|decode|sheet: make and read the self-contained ceiling codes."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from edgeloc.cli import exitcodes
from edgeloc.cli.options import add_json_option
from edgeloc.cli.output import write_json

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
    _add_signing(enc)
    dec = sub.add_parser("decode", help="payload -> pose")
    dec.add_argument("payload", metavar="PAYLOAD")
    add_json_option(dec, "the decoded pose")
    dec.add_argument("--key-file", help="site key, to verify a signed (v2) payload")
    sheet = sub.add_parser(
        "sheet",
        help="write a print-ready sheet (.svg, .pdf or .png by the suffix of -o)",
        description="Write a print-ready landmark sheet. Print at 100 %% and check the "
        "10 cm scale bar with a ruler.",
    )
    _add_pose(sheet, optional=True)
    sheet.add_argument(
        "--size-cm",
        type=float,
        default=None,
        help="symbol width (default 21, or 25 with --sign: a 25x25 code's modules are finer)",
    )
    sheet.add_argument(
        "-o", "--output", required=True, help="FILE.{svg,pdf,png}, or DIR with --batch"
    )
    sheet.add_argument("--dpi", type=int, default=300, help="PNG resolution (default 300)")
    sheet.add_argument(
        "--batch",
        metavar="FILE.csv",
        help="one sheet per row: x,y,z,roll,pitch,yaw[,size_cm] (header row allowed); keep "
        "the file: it is the site's landmark registry ([landmarks] registry)",
    )
    sheet.add_argument(
        "--format", choices=("svg", "pdf", "png"), default="pdf", help="format with --batch"
    )
    _add_signing(sheet)


def _add_signing(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--sign",
        action="store_true",
        help="signed v2 code: 1 cm / 0.1 deg resolution plus a MAC with the site key",
    )
    p.add_argument("--key-file", help="file holding the site key (with --sign)")


def _site_key(args: argparse.Namespace, required: bool) -> bytes | None:
    from edgeloc.errors import EdgelocError
    from edgeloc.runtime.keys import read_site_key

    if args.key_file is None:
        if required:
            raise EdgelocError("--sign needs --key-file FILE (the site key)")
        return None
    return read_site_key(args.key_file)


def _encode(args: argparse.Namespace, pose: tuple[float, ...]) -> str:
    from edgeloc.core.landmark import encode_payload, encode_signed_payload

    if getattr(args, "sign", False):
        return encode_signed_payload(*pose, site_key=_site_key(args, required=True))
    return encode_payload(*pose)


def run(args: argparse.Namespace) -> int:
    from edgeloc.core.landmark import decode_payload

    if args.action == "encode":
        payload = _encode(args, _pose_from_args(args))
        print(_dashed(payload) if args.dashes and len(payload) == 17 else payload)
        return exitcodes.OK
    if args.action == "decode":
        lm = decode_payload(args.payload, _site_key(args, required=False))
        nd = 2 if lm.signed else 1
        print(
            f"x {lm.x:.{nd}f} m  y {lm.y:.{nd}f} m  z {lm.z:.{nd}f} m  "
            f"roll {math.degrees(lm.roll):.0f}  pitch {math.degrees(lm.pitch):.0f}  "
            f"yaw {math.degrees(lm.yaw):.{nd - 1}f} deg"
            + ("  (signed, MAC ok)" if lm.signed else "")
        )
        if args.json:
            out = {"payload": lm.digits, "signed": lm.signed, "x": lm.x, "y": lm.y, "z": lm.z}
            out |= {k: math.degrees(getattr(lm, k)) for k in ("roll", "pitch", "yaw")}
            write_json(out, args.json, indent=None)
        return exitcodes.OK
    return _sheet(args)


def _pose_from_args(args: argparse.Namespace) -> tuple[float, ...]:
    x, y, z, roll, pitch, yaw = (getattr(args, n.upper()) for n in POSE_ARGS)
    return (x, y, z, math.radians(roll), math.radians(pitch), math.radians(yaw))


def _dashed(p: str) -> str:
    return f"{p[0:4]}-{p[4:8]}-{p[8:12]}-{p[12:]}"


def _sheet(args: argparse.Namespace) -> int:
    from edgeloc.errors import EdgelocError
    from edgeloc.formats.sheet import read_landmark_table, write_sheet

    key = _site_key(args, required=args.sign)
    if args.size_cm is None:
        # A signed code has 25 modules instead of 21: at 21 cm its 8.4 mm modules decode
        # only 40 % of the time at 2 m in the simulator, at 25 cm 92 % (docs/sim-camera.md).
        args.size_cm = 25.0 if args.sign else 21.0
    if args.batch is None:
        if any(getattr(args, n.upper()) is None for n in POSE_ARGS):
            raise EdgelocError("sheet needs X Y Z ROLL PITCH YAW, or --batch FILE.csv")
        payload = _encode(args, _pose_from_args(args))
        lay = write_sheet(payload, args.output, args.size_cm, args.dpi, key)
        shown = _dashed(payload) if len(payload) == 17 else payload
        print(f"{args.output}: {shown} on {lay.page}, {args.size_cm:g} cm code")
        return exitcodes.OK
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    for row in read_landmark_table(args.batch):
        x, y, z, roll, pitch, yaw = row.pose
        size = row.size_cm if row.size_cm is not None else args.size_cm
        payload = _encode(args, (x, y, z, *map(math.radians, (roll, pitch, yaw))))
        path = out_dir / f"landmark-{row.line:03d}-{payload}.{args.format}"
        write_sheet(payload, path, size, args.dpi, key)
        print(f"{path}: {payload}")
    return exitcodes.OK
