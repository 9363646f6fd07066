"""atheris harness: landmark payloads, v1 (17 digits) and signed v2 (34 digits + site key).

Input: first byte bit 0 = decode with the site key :data:`SITE_KEY` (else no key), the
rest is the payload text (Latin-1, so every byte is one character).
"""

from __future__ import annotations

import harness
import properties

SITE_KEY = b"fuzz-site-key"  # the key the signed seeds in fuzz/corpus/payload are made with


def check(data: bytes) -> bool:
    if not data:
        return False
    key = SITE_KEY if data[0] & 1 else None
    return properties.check_payload(data[1:].decode("latin-1"), key)


if __name__ == "__main__":
    harness.run(check, ["edgeloc.core.landmark"])
