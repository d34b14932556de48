"""``invlight info``: versions, the JAX backend, and the paper's constants as computed here."""

from __future__ import annotations

import invlight as il
from invlight.cli._common import app, run_command, stdout


@app.command()
@run_command
def info() -> None:
    """Print versions, the JAX device, and the constants of RH01 (Â_l, c1…c5) as computed."""
    import jax
    from rich.table import Table

    sh = il.sh
    stdout().print(f"invlight {il.__version__}, jax {jax.__version__} on {jax.default_backend()}"
                   f" (float64: {jax.config.jax_enable_x64})")
    table = Table(title="RH01 constants (closed forms)")
    table.add_column("name")
    table.add_column("value", justify="right")
    for l in range(7):
        table.add_row(f"Â_{l}", f"{sh.clamped_cosine_coefficient(l):.6f}")
    for name in ("Y00", "Y1", "Y2_XY", "Y20", "Y22", "C1", "C2", "C3", "C4", "C5"):
        table.add_row(name, f"{getattr(sh, name):.6f}")
    stdout().print(table)
