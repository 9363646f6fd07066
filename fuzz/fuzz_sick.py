"""atheris harness: SICK LMS200 telegrams (LMS→host with 13…16 distance bits, host→LMS).

Run by ``scripts/fuzz.sh --only sick``; by hand: ``.venv/bin/python fuzz/fuzz_sick.py
fuzz/corpus/sick -max_total_time=30``.
"""

from __future__ import annotations

import harness
import properties

if __name__ == "__main__":
    harness.run(properties.check_sick, ["edgeloc.drivers.sick_lms200_codec"])
