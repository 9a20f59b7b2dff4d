"""How the recipe stores a drawn number."""


def round6(value: float) -> float:
    """Rounded to 6 decimals: a record holds what the scene was built with, in every process."""
    return round(float(value), 6)
