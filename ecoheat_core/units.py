"""The one place for unit conversions. Everything inside the core is SI (m, s, kg, W, J),
temperatures in degrees Celsius where the name says ``_c`` and kelvin where it says ``_k``."""

MPH_TO_MPS = 0.44704
KPH_TO_MPS = 1.0 / 3.6
RPM_TO_RADPS = 2.0 * 3.141592653589793 / 60.0
ZERO_C_IN_K = 273.15
MJ_PER_J = 1e-6
KWH_TO_J = 3.6e6


def mph_to_mps(v_mph: float) -> float:
    return v_mph * MPH_TO_MPS


def mps_to_mph(v_mps: float) -> float:
    return v_mps / MPH_TO_MPS


def kph_to_mps(v_kph: float) -> float:
    return v_kph * KPH_TO_MPS


def mps_to_kph(v_mps: float) -> float:
    return v_mps / KPH_TO_MPS


def rpm_to_radps(n_rpm: float) -> float:
    return n_rpm * RPM_TO_RADPS


def radps_to_rpm(w_radps: float) -> float:
    return w_radps / RPM_TO_RADPS


def c_to_k(t_c: float) -> float:
    return t_c + ZERO_C_IN_K


def k_to_c(t_k: float) -> float:
    return t_k - ZERO_C_IN_K


def j_to_mj(e_j: float) -> float:
    return e_j * MJ_PER_J


def l_per_100km(fuel_kg: float, distance_m: float, density_kg_per_l: float) -> float:
    """Fuel consumption in L/100 km from a fuel mass and a distance."""
    if distance_m <= 0:
        return float("nan")
    return fuel_kg / density_kg_per_l / (distance_m / 1e5)


MILE_M = 1609.344
US_GALLON_L = 3.785411784


def mpg(fuel_kg: float, distance_m: float, density_kg_per_l: float) -> float:
    """Fuel economy in miles per US gallon from a fuel mass and a distance."""
    if fuel_kg <= 0:
        return float("nan")
    return (distance_m / MILE_M) / (fuel_kg / density_kg_per_l / US_GALLON_L)


KWH_PER_US_GALLON_GASOLINE = 33.705  # the EPA's energy of one gallon of gasoline (MPGe)


def mpg_e(energy_j: float, distance_m: float) -> float:
    """Miles per gallon of gasoline equivalent (the EPA's MPGe) of an energy over a distance."""
    if energy_j <= 0:
        return float("nan")
    return (distance_m / MILE_M) / (energy_j / (KWH_PER_US_GALLON_GASOLINE * KWH_TO_J))
