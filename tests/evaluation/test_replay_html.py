"""The interactive 3-D replay page (issue 14): self-contained, small enough for the
paper run, every UAV's data in it, clear errors, and a real headless Chromium that
renders it without an error and redraws when the time slider moves."""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from helpers_evaluation import straight_record

from uav_subsume_env.evaluation import EpisodeRecord, record_episode
from uav_subsume_env.evaluation.replay_html import (
    OVERLAY_LAYERS,
    replay_payload,
    write_html_replay,
)

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # WebGL without a GPU: ANGLE on SwiftShader (software)
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
MAX_BYTES = 5_000_000


@pytest.fixture(scope="module")
def paper_record() -> EpisodeRecord:
    """The paper run, flown in full (7 UAVs, up to 200 s), as `evaluate --figures`
    records it."""
    return record_episode("paper", seed=0)


@pytest.fixture(scope="module")
def paper_page(paper_record, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "paper_seed0_replay.html"
    return write_html_replay(paper_record, out)


def _payload(page: Path) -> dict:
    text = page.read_text(encoding="utf-8")
    m = re.search(
        r'<script type="application/json" id="replay-data">(.*?)</script>', text, re.S
    )
    assert m, "no data block"
    return json.loads(m.group(1))


# ---------------------------------------------------------------------- the file


def test_page_is_self_contained(paper_page):
    text = paper_page.read_text(encoding="utf-8")
    # no element loads anything: no src/href/poster/data attribute at all, no <link>
    assert not re.search(r"<(link|img|iframe|embed|object|source|base)\b", text, re.I)
    assert not re.search(r"<script[^>]*\ssrc\s*=", text, re.I)
    assert not re.search(
        r"\b(src|href|poster|action)\s*=\s*[\"']?\s*(https?:)?//", text
    )
    # no module import, fetch, request, worker or CSS import of anything
    assert not re.search(r"\bimport\s*(\(\s*)?[\"'`]", text)
    assert not re.search(r"\bimport\s[^;\n]{0,200}\sfrom\s*[\"'`]", text)
    for api in ("fetch(", "XMLHttpRequest", "WebSocket", "EventSource", "sendBeacon"):
        assert api not in text, api
    assert not re.search(r"@import|url\(\s*[\"']?\s*(https?:)?//", text)
    # the only absolute URL is the XHTML namespace that three.js creates canvases in
    urls = set(re.findall(r"https?://[^\s\"'`)<>]+", text))
    assert urls <= {"http://www.w3.org/1999/xhtml"}, urls
    # and the browser is told to fetch nothing at all
    assert "default-src 'none'" in text and "connect-src 'none'" in text
    # three.js is inline, with its licence
    assert "var THREE=" in text and "three.js authors" in text
    assert "Permission is hereby granted" in text


def test_paper_page_is_small(paper_record, paper_page, capsys):
    size = paper_page.stat().st_size
    with capsys.disabled():
        print(f"\npaper run replay page: {size / 1e6:.2f} MB ({size} bytes)")
    assert size < MAX_BYTES / 2, size  # well under the 5 MB budget
    # a 10x denser record (every substep) is decimated to the same budget
    T = len(paper_record.t)
    fine = np.linspace(0, T - 1, 10 * T)
    k = np.minimum(np.round(fine).astype(int), T - 1)
    dense = paper_record.replace(
        t=np.linspace(paper_record.t[0], paper_record.t[-1], len(fine)),
        **{
            name: getattr(paper_record, name)[k]
            for name in (
                "p_n", "alive", "arrived", "collision_kind", "uav_distance",
                "wall_clearance", "agl", "activity", "delta", "Va",
            )
        },
    )  # fmt: skip
    page = write_html_replay(dense, paper_page.with_name("dense.html"))
    data = _payload(page)
    assert page.stat().st_size < MAX_BYTES
    assert data["decimation"]["recorded"] == len(fine)
    assert data["decimation"]["kept"] == len(data["t"]) <= 2000
    assert len(data["uavs"][0]["p"]) == 3 * len(data["t"])


def test_page_has_every_uav(paper_record, paper_page):
    rec = paper_record
    data = _payload(paper_page)
    U = rec.n_uavs
    assert data["agents"] == list(rec.agents) and len(data["uavs"]) == U == 7
    n = len(data["t"])
    assert n == len(rec.t) <= 2000  # recorded at 10 Hz: nothing to decimate
    np.testing.assert_allclose(data["t"], rec.t, atol=6e-4)
    for u, d in enumerate(data["uavs"]):
        p = np.asarray(d["p"]).reshape(n, 3)  # E, N, h
        assert len(d["du"]) == len(d["dw"]) == len(d["agl"]) == len(d["va"]) == n
        enu = rec.p_n[:, u][:, [1, 0, 2]] * [1, 1, -1]
        np.testing.assert_allclose(p, enu, atol=0.06)
        assert d["end"] == "arrived" and rec.arrived[-1, u]
        # the last flown sample is the arrival sample
        assert not rec.alive[d["last"], u] and rec.alive[d["last"] - 1, u]
        finite = [x for x in d["du"] if x is not None]
        closest = np.nanmin(rec.uav_distance[: d["last"] + 1, u])
        assert min(finite) == pytest.approx(closest, abs=0.06)
    assert len(data["buildings"]) == len(rec.footprints) == 14
    assert sorted(b["top"] for b in data["buildings"]) == sorted(rec.tops.tolist())
    assert [w["goal"] for w in data["waypoints"]] == [False, True]
    assert data["waypoints"][1]["p"] == [6500.0, 0.0, 1000.0]
    # path colours: the highest active layer that is not an overlay (wind)
    assert "wind" in OVERLAY_LAYERS
    assert [data["layers"][c] for c in data["colorLayers"]] == [
        x for x in reversed(rec.layers) if x not in OVERLAY_LAYERS
    ]
    shares = data["layerShare"]
    assert sum(shares) + data["noneShare"] == pytest.approx(100.0, abs=0.5)
    assert shares[rec.layers.index("ground")] > 0  # the paper run descends to 40 m
    assert "wind: active" in data["overlayNote"]


def test_layer_colours_match_the_activity_figure(paper_record):
    from matplotlib.colors import to_hex

    from uav_subsume_env.evaluation.figures import _plt, plot_activity

    fig = plot_activity(paper_record)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    want = {lab: to_hex(h.get_color()) for h, lab in zip(handles, labels)}
    _plt().close(fig)
    data = replay_payload(paper_record)
    got = dict(zip(data["layers"], data["layerColors"]))
    assert got == want


def test_decimation_keeps_events_and_folds_extremes():
    # UAV 0 crashes at sample 37; the 42 m approach at sample 50 and the collision
    # layer's samples 3..5 fall between kept samples
    rec = straight_record(T=101, U=2, crash_at=37, arrive_at=90)
    data = replay_payload(rec, max_samples=8)
    t = np.asarray(data["t"])
    assert len(t) <= 8 + 4
    col = data["collisions"]
    assert len(col) == 1 and col[0]["uav"] == 0 and col[0]["name"] == "building"
    assert t[col[0]["j"]] == pytest.approx(37.0) == col[0]["t"]
    u0, u1 = data["uavs"]
    assert (u0["end"], u1["end"]) == ("crash", "arrived")
    assert t[u0["last"]] == pytest.approx(37.0) and t[u1["last"]] == pytest.approx(90.0)
    assert min(x for x in u1["du"] if x is not None) == pytest.approx(42.0)
    coll = rec.layers.index("collision")
    assert coll in u1["code"]  # the short collision-avoidance burst is kept
    # a one-sample record is still a page (a point per UAV)
    one = straight_record(T=1, U=2)
    assert len(replay_payload(one)["t"]) == 1


def test_bad_input_errors(tmp_path):
    rec = straight_record(T=5, U=2)
    with pytest.raises(ValueError, match="needs an EpisodeRecord"):
        write_html_replay({"t": [0.0]}, tmp_path / "x.html")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="does not exist"):
        write_html_replay(rec, tmp_path / "missing" / "x.html")
    with pytest.raises(ValueError, match=r"\.html"):
        write_html_replay(rec, tmp_path / "x.png")
    with pytest.raises(ValueError, match="max_samples"):
        write_html_replay(rec, tmp_path / "x.html", max_samples=1)
    empty = EpisodeRecord(
        t=[0.0],
        p_n=np.zeros((1, 0, 3)),
        alive=np.zeros((1, 0), bool),
        arrived=np.zeros((1, 0), bool),
        collision_kind=np.zeros((1, 0), np.int8),
        uav_distance=np.zeros((1, 0)),
        wall_clearance=np.zeros((1, 0)),
        agl=np.zeros((1, 0)),
        activity=np.zeros((1, 0, 1), bool),
        delta=np.zeros((1, 0, 4)),
        Va=np.zeros((1, 0)),
        layers=("waypoint",),
        agents=(),
    )
    with pytest.raises(ValueError, match="nothing to replay"):
        write_html_replay(empty, tmp_path / "x.html")
    assert not (tmp_path / "x.html").exists()


def test_cli_render_and_evaluate_write_the_page(tmp_path):
    from uav_subsume_env.cli import main

    page = tmp_path / "pages" / "out.html"
    rc = main([
        "render", "--seed", "1", "--time-limit", "1", "--out", str(tmp_path / "r"),
        "--formats", "png", "--animation", "none", "--html", str(page),
    ])  # fmt: skip
    assert rc == 0 and page.stat().st_size > 100_000
    assert len(_payload(page)["uavs"]) == 7
    assert (tmp_path / "r" / "paper_seed1_top_view.png").exists()  # still the figures
    assert main(["render", "--html", str(tmp_path / "x.png"), "--time-limit", "1"]) == 2
    out = tmp_path / "ev"
    rc = main([
        "evaluate", "--episodes", "1", "--workers", "1", "--time-limit", "1",
        "--figures", "--out", str(out), "--quiet",
    ])  # fmt: skip
    assert rc == 0
    assert (out / "figures" / "paper_seed0_replay.html").stat().st_size > 100_000


# ---------------------------------------------------------------------- the browser


def _png(data_url_or_bytes) -> np.ndarray:
    from PIL import Image

    raw = data_url_or_bytes
    if isinstance(raw, str):
        raw = base64.b64decode(raw.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(raw)).convert("RGBA"), dtype=np.int16)


def _wait_for(page, expression: str, timeout_s: float) -> None:
    """Poll ``expression`` until it is truthy (``wait_for_function`` would evaluate
    it with ``eval``, which the page's Content-Security-Policy forbids)."""
    deadline = time.monotonic() + timeout_s
    while not page.evaluate(expression):
        if time.monotonic() > deadline:
            raise AssertionError(
                f"timed out after {timeout_s} s waiting for {expression}"
            )
        page.wait_for_timeout(50)


def test_page_renders_in_headless_chromium(paper_page):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} not found (Debian package chromium; CI installs it)")
    assert shutil.which(CHROMIUM)
    from playwright.sync_api import sync_playwright

    url = paper_page.resolve().as_uri()
    errors: list[str] = []
    requests: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True
        )
        try:
            ctx = browser.new_context(viewport={"width": 960, "height": 600})

            def route(r):
                if r.request.url == url:
                    r.continue_()
                else:  # anything else would be a network fetch
                    requests.append(r.request.url)
                    r.abort()

            ctx.route("**/*", route)
            page = ctx.new_page()

            def console(m):
                if m.type == "error":
                    errors.append(f"console: {m.text}")

            page.on("console", console)
            page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
            page.goto(url)
            ready = "!!window.__replay && (window.__replay.ready || !!__replay.error)"
            _wait_for(page, ready, 25)
            assert page.evaluate("window.__replay.error || null") is None
            n = len(_payload(paper_page)["t"])
            assert page.evaluate("window.__replay.samples") == n
            canvas = "document.querySelector('#view canvas').toDataURL('image/png')"

            def settle():
                page.evaluate(
                    "() => new Promise(r => requestAnimationFrame(() => "
                    "requestAnimationFrame(() => r())))"
                )

            settle()
            # the scene itself (WebGL canvas, no HTML panels): shaded, many colours
            end = _png(page.evaluate(canvas))
            # and what the page shows there (labels composited over the scene)
            clip = {"x": 200, "y": 80, "width": 560, "height": 360}
            shot_end = _png(page.screenshot(clip=clip))
            h, w = end.shape[:2]
            assert (h, w) == (600, 960)
            assert (end[..., 3] > 0).mean() > 0.5  # the ground fills most of the view
            rgb = end[..., :3]
            assert rgb.std() > 8.0
            colours = np.unique((rgb // 8).reshape(-1, 3), axis=0)
            assert len(colours) > 60, len(colours)
            # move the slider to the start: the paths and aircraft move
            page.evaluate(
                "() => { const s = document.getElementById('slider'); s.value = '0';"
                " s.dispatchEvent(new Event('input', {bubbles: true})); }"
            )
            settle()
            assert page.evaluate("window.__replay.cursor()") == 0
            start = _png(page.evaluate(canvas))
            changed = np.abs(start[..., :3] - end[..., :3]).max(axis=2) > 24
            assert changed.mean() > 0.002, changed.mean()
            shot = _png(page.screenshot(clip=clip))
            assert shot[..., :3].std() > 8.0
            assert len(np.unique((shot[..., :3] // 8).reshape(-1, 3), axis=0)) > 30
            moved = np.abs(shot[..., :3] - shot_end[..., :3]).max(axis=2) > 24
            assert moved.mean() > 0.002, moved.mean()
            assert page.inner_text("#readout-t").strip() == "t = 0.0 s"
            rows = page.locator("#readout-body tr")
            assert rows.count() == 7
            first = rows.nth(0).inner_text()
            assert any(x in first for x in (*_payload(paper_page)["layers"], "none"))
            # play a little: the cursor advances
            page.evaluate("document.getElementById('play').click()")
            _wait_for(page, "window.__replay.cursor() > 3", 10)
            page.evaluate("window.__replay.pause()")
        finally:
            browser.close()
    assert not errors, errors
    assert not requests, requests
