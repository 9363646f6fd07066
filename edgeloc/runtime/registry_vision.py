"""The vision stage with the landmark registry: each frame's codes are screened against the
site's list and the current estimate (:class:`~edgeloc.core.registry.RegistryScreen`) before
the loop counts them and the fusion sees the fix; rejected codes carry the reasons
``unlisted`` and ``unexpected-place`` in the status record's ``rejections``. The lasers'
evidence for an out-of-place code is AMCL's fit of the stack's fresh scans at the code's
fix against the estimate (the fusion's reset test, ``[fusion] reset_fit_margin``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from edgeloc.core.registry import RegistryScreen


class ScreenedVision:
    """A vision pipeline (``process``) followed by ``screen``, with the estimate
    ``estimate()`` (pose, covariance) and the time ``now()`` of each frame's processing."""

    def __init__(
        self,
        inner: Any,
        screen: RegistryScreen,
        estimate: Callable[[], tuple[np.ndarray, np.ndarray]],
        now: Callable[[], float],
        lasers_prefer: Callable[[np.ndarray], bool] | None = None,
    ) -> None:
        self.inner = inner
        self.screen = screen
        self.estimate = estimate
        self.now = now
        self.lasers_prefer = lasers_prefer

    def process(self, rgb: Any, depth: Any = None, *, depth_registered: bool | None = None) -> Any:
        result = self.inner.process(rgb, depth, depth_registered=depth_registered)
        if not result.observations:
            return result
        pose, covariance = self.estimate()
        return self.screen(result, self.now(), pose, covariance, self.lasers_prefer)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)  # params, site_key, ... of the pipeline


def laser_preference(stack: Any, margin: float, max_age_s: float, now: Callable[[], float]) -> Any:
    """``lasers_prefer(pose)`` for a :class:`~edgeloc.runtime.localizer.LocalizationStack`:
    its scans (no older than ``max_age_s``) fit better at ``pose`` than at the estimate by
    more than ``margin`` (mean log-likelihood per beam)."""

    def lasers_prefer(pose: np.ndarray) -> bool:
        t = stack.last_scans_t
        if not stack.last_scans or t is None or now() - t > max_age_s:
            return False
        current = stack.pose()[0]
        fit = stack.amcl.fit(
            np.stack([np.asarray(pose, dtype=np.float64), current]), stack.last_scans
        )
        return bool(fit[0] > fit[1] + margin)

    return lasers_prefer
