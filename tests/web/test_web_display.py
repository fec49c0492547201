"""The page shows modes, margins and vehicles as GET /api/config's `display` defines them: no copy in the JS."""

from __future__ import annotations

from typing import Any

import httpx
from rsv_web_testing import Server

from rsv_engine.control.modes import MARGIN_COLORS, MODE_COLORS, MODE_LABELS, mode_hex


def _rgb(hex_color: str) -> str:
    """#rrggbb as the browser's computed style writes it."""
    r, g, b = (int(hex_color[i : i + 2], 16) for i in (1, 3, 5))
    return f"rgb({r}, {g}, {b})"


def test_mode_colours_labels_and_palette_are_the_served_ones(server: Server, context: Any) -> None:
    display = httpx.get(f"{server.url}/api/config").json()["display"]
    assert display["mode_colors"] == {m: mode_hex(m) for m in MODE_COLORS} and display["mode_labels"] == MODE_LABELS
    run = server.start_run("paper", speed=2.0)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{server.url}/?viewer=off#run={run['id']}")
    page.wait_for_function("document.querySelectorAll('.vehicle .mode').length === 6", timeout=30_000)

    # A badge of every served mode (made here: a short run shows only some) has the served colour.
    shown = page.evaluate(
        """(modes) => Object.fromEntries(modes.map((m) => {
             const b = document.createElement("span"); b.className = `mode mode-${m}`; document.body.append(b);
             const c = getComputedStyle(b).color; b.remove(); return [m, c]; }))""",
        display["modes"],
    )
    assert shown == {m: _rgb(c) for m, c in display["mode_colors"].items()}
    # The run's own cards: each badge the served word and colour of its mode.
    badges = page.evaluate(
        """() => [...document.querySelectorAll('.vehicle .mode')].map((b) =>
             [b.className.replace('mode mode-', ''), b.textContent, getComputedStyle(b).color])"""
    )
    assert badges and all(text == display["mode_labels"][m] and color == _rgb(display["mode_colors"][m])
                          for m, text, color in badges), badges  # fmt: skip
    # The vehicles' colours (cards and charts) are the served palette (the cards are sorted by urgency).
    vc = page.evaluate("() => [...document.querySelectorAll('.vehicle')].map((c) => c.style.getPropertyValue('--vc'))")
    assert sorted(vc) == sorted(display["vehicle_palette"][:6])
    # The battery meters' colours, and the map legend: one row per served mode, in the served colour and word.
    meters = page.evaluate(
        """() => ['ok', 'warn', 'danger'].map((k) =>
             getComputedStyle(document.documentElement).getPropertyValue(`--margin-${k}`).trim())"""
    )
    assert meters == [MARGIN_COLORS[k] for k in ("ok", "warn", "danger")]
    page.wait_for_selector(".map-legend")
    legend = page.evaluate(
        """() => [...document.querySelectorAll('.map-legend > div')].slice(0, 4).map((r) =>
             [r.textContent, getComputedStyle(r.querySelector('.sw')).borderTopColor])"""
    )
    assert legend == [[display["mode_labels"][m], _rgb(display["mode_colors"][m])] for m in display["modes"]]
    assert not errors, errors
