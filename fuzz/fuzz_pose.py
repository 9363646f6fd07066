"""atheris harness: the saved-pose file read at start-up (``runtime.pose_store``).

Input: first byte even = the file's text (UTF-8 with replacement) through ``parse``; odd =
the raw bytes as ``pose.json`` (and their first half as ``pose.json.prev``) through
``PoseStore.load``, which must never raise.
"""

from __future__ import annotations

import logging

import harness
import properties


def check(data: bytes) -> bool:
    if not data:
        return False
    if data[0] & 1 == 0:
        return properties.check_pose_text(data[1:].decode("utf-8", "replace"))
    return properties.check_pose_file(data[1:])


if __name__ == "__main__":
    logging.disable(logging.CRITICAL)  # load() warns about every bad file it skips
    harness.run(check, ["edgeloc.runtime.pose_store"])
