"""A game replay: one self-contained HTML file, the report plus its renderer.

`replay_html(report)` returns a page (STYLE: a replay is data plus a
renderer) that needs no network: the report is embedded as JSON in a
`<script type="application/json">` with every `<` written as `\\u003c` (so
no string in the report can close the script element), next to the field
geometry of the rules (arena, 24 zones; `field_geometry`), and the renderer
(`static/viewer.js`, plain JavaScript drawing SVG) and its stylesheet are
inlined. The page reads only what the report holds: navgraph, machines and
their state events, robots and their drive and skill events, orders,
deliveries and point entries.

Called by `sim_ctrl.cli.view` (sim-ctrl view), `sim_ctrl.viewer.live` and
`sim_ctrl.viewer.tournament` (print-results --html).
"""

from __future__ import annotations

import html
import json
from functools import cache
from importlib import resources
from typing import Any

from sim_ctrl.sim import field

REQUIRED = ("teams", "seed", "navgraph", "machines", "robots", "orders", "points", "events")
"""Report fields the renderer needs; `replay_html` refuses a report without them."""


@cache
def _static(name: str) -> str:
    return resources.files("sim_ctrl.viewer").joinpath("static", name).read_text("utf-8")


def field_geometry() -> dict[str, Any]:
    """The arena and its 24 zones (rules §2.2) in metres, as the renderer draws them."""
    return {
        "x_min": field.FIELD_X_MIN,
        "x_max": field.FIELD_X_MAX,
        "y_min": field.FIELD_Y_MIN,
        "y_max": field.FIELD_Y_MAX,
        "zones": [
            {
                "name": field.zone_name(zone),
                "team": str(field.zone_half(zone)),
                "rect": list(field.zone_rect(zone)),
            }
            for zone in range(1, field.ZONE_COUNT + 1)
        ],
    }


def embed_json(value: Any) -> str:
    """`value` as JSON safe inside a <script> element: no `<`, `>` or `&` characters
    (JSON's \\u escapes mean the same to JSON.parse)."""
    text = json.dumps(value, separators=(",", ":"), ensure_ascii=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def replay_html(report: dict[str, Any], *, title: str = "", mode: str = "replay") -> str:
    """The self-contained viewer page of `report`.

    Raises:
        ValueError: the report lacks a field the viewer draws (names the field).
    """
    missing = [key for key in REQUIRED if key not in report]
    if missing:
        raise ValueError(f"not a game report: no {', '.join(missing)} field")
    teams = report.get("teams") or ["", ""]
    title = title or f"{teams[0] or '-'} vs {teams[1] or '-'}, seed {report.get('seed')}"
    page = _static("page.html")
    parts = {
        "{{TITLE}}": html.escape(title),
        "{{MODE}}": html.escape(mode),
        "{{CSS}}": _static("viewer.css"),
        "{{REPORT}}": embed_json(report),
        "{{FIELD}}": embed_json(field_geometry()),
        "{{JS}}": _static("viewer.js"),
    }
    for key, value in parts.items():
        page = page.replace(key, value, 1)
    return page
