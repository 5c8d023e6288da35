"""The price of a channel: one scenario run with its channel and again with an ideal one.

>>> from teleadapt.scenario import load_scenario
>>> from teleadapt.channel import transparency_price
>>> sc = load_scenario("paper-ideal-object1").override({"channel.delay_s": 0.05, "duration": 8.0})
>>> price = transparency_price(sc)   # {"price_shift_contact_m": ..., "with": {...}, "without": {...}}

docs/channel.md describes the channel, its passivity layer and these numbers.
"""


import math

from teleadapt.scenario import Scenario

__all__ = ["ideal_channel", "transparency_price", "PRICE_KEYS"]

#: price key -> the metric it is the difference of (this run minus the ideal-channel run)
PRICE_KEYS = {
    "price_shift_contact_m": "leader_follower_shift_contact_undelayed_m",
    "price_position_error_free_rms_m": "position_error_free_rms_undelayed_m",
    "price_force_error_steady_rel": "force_error_steady_rel",
    "price_force_error_steady_abs_N": "force_error_steady_abs_N",
}


def ideal_channel(sc: Scenario) -> Scenario:
    """``sc`` with no delay, jitter or loss and the passivity layer off (the paper's channel)."""
    d = {"delay_s": 0.0, "jitter_s": 0.0, "loss": 0.0, "burst": 1.0}
    return sc.override({"channel": {"delay_s": 0.0, "forward": d, "backward": d, "passivity": "off"}})


def transparency_price(sc: Scenario) -> dict:
    """Run ``sc`` and :func:`ideal_channel` of it; the metrics of both and their differences.

    Returns ``{price key: this run's metric - the ideal run's (NaN where either is NaN), "with":
    metrics of sc, "without": metrics of the ideal run}``; the price keys are :data:`PRICE_KEYS`.
    """
    from teleadapt.metrics import compute_metrics
    from teleadapt.sim import simulate

    m1 = compute_metrics(simulate(sc))
    m0 = compute_metrics(simulate(ideal_channel(sc)))
    out: dict = {}
    for k, base in PRICE_KEYS.items():
        a, b = m1.get(base, math.nan), m0.get(base, math.nan)
        out[k] = float(a - b) if (math.isfinite(a) and math.isfinite(b)) else math.nan
    out["with"] = m1
    out["without"] = m0
    return out


#: the metrics ``teleadapt channel-price`` shows for both runs
SHOWN = ("position_error_free_rms_m", "position_error_free_rms_undelayed_m", "leader_follower_shift_contact_undelayed_m",
         "force_error_steady_rel", "energy_min_J", "energy_ports_min_J", "energy_ends_min_J", "dissipated_J", "packets_lost",
         "delay_seen_round_trip_mean_s", "F_e_max_N", "F_h_max_N", "finite")


def register(app, console) -> None:
    """``teleadapt channel-price``."""
    from typing import Annotated

    import typer

    @app.command("channel-price")
    def channel_price(
        spec: Annotated[str, typer.Argument(help="Preset name or scenario TOML file.")],
        set_: Annotated[list[str] | None, typer.Option("--set", help="Override KEY=VALUE, e.g. "
                                                       "--set channel.delay_s=0.05.")] = None,
        json_: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    ) -> None:
        """Run a scenario with its channel and with an ideal one; print what the channel costs.

        Exit status 0, 1 when either run produced non-finite values, 2 for bad input.
        """
        from rich.table import Table

        from teleadapt.cli import _load
        from teleadapt.trace import json_dumps

        sc = _load(spec, set_)
        try:
            res = transparency_price(sc)
        except ValueError as e:
            console.print(f"[red]error:[/red] {sc.name}: the model builder refused the scenario: {e}")
            raise typer.Exit(2) from None
        if json_:
            typer.echo(json_dumps(res))
        else:
            t = Table(title=f"channel price: {sc.name}")
            for c in ("metric", "this channel", "ideal channel", "price"):
                t.add_column(c, justify="left" if c == "metric" else "right")
            price_of = {v: k for k, v in PRICE_KEYS.items()}
            for k in SHOWN:
                a, b = res["with"][k], res["without"][k]
                p = res.get(price_of.get(k, ""), "")
                fmt = (lambda x: f"{x:.6g}" if isinstance(x, float) else str(x))
                t.add_row(k, fmt(a), fmt(b), fmt(p) if p != "" else "")
            console.print(t)
        if not (res["with"]["finite"] and res["without"]["finite"]):
            raise typer.Exit(1)
