"""The paper's example and tables as data (Chang & Liao 1990, section 4).

The package carries its own copy of the transcribed Tables 1-3
(``jaxgran/data/chang_liao_1990_tables.json``), with notes on what the tables leave
ambiguous, so users need nothing beside the installed package.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

__all__ = ["EXAMPLE", "paper_tables"]


@lru_cache(maxsize=1)
def paper_tables() -> dict:
    """The transcribed tables: ``example``, ``table1_applied_stress``,
    ``table2_strains_times_1e-4``, ``table3`` and ``notes``."""
    text = resources.files("jaxgran").joinpath("data/chang_liao_1990_tables.json").read_text()
    return json.loads(text)


def _example() -> dict:
    ex = paper_tables()["example"]
    return {
        "particles": ex["particles"],
        "contacts": ex["contacts"],
        "mean_coordination": ex["mean_coordination"],
        "radius": ex["radius_in"],
        "box": tuple(ex["box_in"]),
        "kn": ex["kn_lb_per_in"],
        "ks": ex["ks_lb_per_in"],
        "G": ex["G_lb_in_per_rad"],
    }


EXAMPLE = _example()
"""The example's numbers: 276 disks of radius 0.25 in, 695 contacts, z = 5.03,
kn = 1000 lb/in, ks = 100 lb/in, G = 100 lb-in/rad."""
