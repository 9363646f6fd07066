"""Configuration sections, one module per area; each module lists its sections in SECTIONS.

The loader (:mod:`edgeloc.runtime.config`) imports every module here, so keep them
light: dataclass declarations only, or re-exports of parameter classes declared in
``core``/``drivers``/``sim`` with :func:`edgeloc.schema.section`.
"""
