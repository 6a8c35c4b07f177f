"""Controller parameters: the paper's numbers (config ``paper``) plus the open choices."""

from __future__ import annotations

from dataclasses import dataclass

from biped_sim.config import ModelConfig

from .errors import ControlError


@dataclass(frozen=True)
class ControlParams:
    """Everything the combined controller (Eq. 24) needs, validated.

    kp [N/m] (3,): diag(K_p) = (20, 290, Kp_z); d: the scalar feedforward gain D;
    psi_desired [m] (3,); ff: amplitudes [N m], frequencies [rad/s] and thresholds of
    Eqs. 18-23; signs of each feedforward term (+1/-1, open choices); psi_point
    ('head_top'|'head_centre'), psi_reference ('toe'|'ankle'|'heel'|'contact_point'),
    psi_offset [m] forward, psi_axes ('world_parallel'|'head_fixed'), slide_time [s].
    """
    kp: tuple
    d: float
    psi_desired: tuple
    ff: dict
    sign_t2: int
    sign_t3: int
    sign_t5: int
    sign_t6: int
    sign_t7: int
    sign_w8: int
    psi_point: str
    psi_reference: str
    psi_offset: float
    psi_axes: str
    slide_time: float


def control_params(cfg: ModelConfig, *, case: int | None = None, kpz: float | None = None,
                   d: float | None = None) -> ControlParams:
    """Parameters for a paper case (1-5) or explicit gains (``kpz`` [N/m], ``d``)."""
    if case is not None:
        if case not in cfg.cases:
            raise ControlError(f"unknown case {case!r}; the paper has cases {sorted(cfg.cases)}")
        kpz_c, d_c = cfg.cases[case]
        kpz = kpz_c if kpz is None else kpz
        d = d_c if d is None else d
    if kpz is None or d is None:
        raise ControlError("give a case or both kpz and d")
    if kpz < 0 or d < 0:
        raise ControlError(f"gains must not be negative, got kpz={kpz!r}, d={d!r}")
    ch = cfg.choice
    return ControlParams(
        kp=(cfg.kp_x, cfg.kp_y, float(kpz)), d=float(d), psi_desired=tuple(cfg.psi_desired),
        ff=dict(cfg.feedforward),
        sign_t2=int(ch("sign_t2")), sign_t3=int(ch("sign_t3")), sign_t5=int(ch("sign_t5")),
        sign_t6=int(ch("sign_t6")), sign_t7=int(ch("sign_t7")), sign_w8=int(ch("sign_w8")),
        psi_point=str(ch("psi_point")), psi_reference=str(ch("psi_reference")),
        psi_offset=float(ch("psi_reference_offset")), psi_axes=str(ch("psi_axes")),
        slide_time=float(ch("psi_reference_slide_time")),
    )
