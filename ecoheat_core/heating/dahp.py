"""Discharge air heating power (fresh-air mode): ``P_DAHP = c_p (T_ain - T_amb) m_bl``."""

from __future__ import annotations

CP_AIR_J_PER_KGK = 1006.0  # dry air near 0-40 C


def p_dahp_w(t_ain_c: float, ambient_c: float, m_bl_kgps: float) -> float:
    """Heating power delivered by the vent air relative to ambient, W (positive = heating)."""
    return CP_AIR_J_PER_KGK * (t_ain_c - ambient_c) * m_bl_kgps
