"""The lab page in a real headless Chromium (Debian's /usr/bin/chromium, driven by Playwright) against
a real `pdimpact serve` on 127.0.0.1 with tiny plates: the form (display units, changed fields only,
nose fields, hints, the cost estimate and its confirmation), a job from submit to its figures, the
URL that keeps it and the focus that follows it, server errors under their fields, cancel, compare
(and its CSV), the job list (label, timestamps, search, paging, delete), an ensemble, the phone
width and the dark scheme. The screenshots under docs/screenshots/ are taken here, on every run."""
from __future__ import annotations

import csv
import io
import os
import re
import shlex
import shutil
import subprocess

import httpx
import pytest
from svc_helpers import ROOT, LiveServer, tiny, wait_status

from engine.columns import LEDGER_TERMS, column
from engine.presets import preset
from engine.scene import Material, Numerics, Plate, Projectile
from service.results.render import LEDGER_STYLE

playwright = pytest.importorskip("playwright.sync_api")

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
if not os.path.exists(CHROMIUM):
    if os.environ.get("CI"):
        raise RuntimeError("CI must install Debian's chromium for the browser test (see .ci/run)")
    pytest.skip("no chromium on this machine (apt-get install chromium)", allow_module_level=True)

# flags for a closed network and a root user, as this workplace's machines need
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]
SHOTS = ROOT / "docs" / "screenshots"
DESKTOP = {"width": 1280, "height": 900}
PHONE = {"width": 390, "height": 844}
WAIT_MS = 180_000  # a tiny job, with the kernels' first compile on a cold cache
SECTIONS = {"plate": Plate, "material": Material, "projectile": Projectile, "numerics": Numerics}
# the form shows lengths in mm, times in µs (the step in ns) and masses in g: SI value x scale
SCALE = {"m": 1e3, "s": 1e6, "kg": 1e3}


TOKEN = "lab-token-123456"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """One service with one worker for the module's tests (a start costs seconds; its jobs do not clash).
    It has a token, as a shared lab would: each tab is asked for it on its first write."""
    tmp = tmp_path_factory.mktemp("lab")
    s = LiveServer(tmp / "data", 1, tmp / "server.log", env={"PDIMPACT_TOKEN": TOKEN}).start()
    s.client.headers["Authorization"] = f"Bearer {TOKEN}"
    yield s
    s.shutdown()


@pytest.fixture(scope="module")
def finished(server):
    """One finished tiny job, posted with curl's body, for the tests that only read one."""
    job = server.client.post("/jobs", json=tiny("hemispherical", 155.0, numerics={"snapshots": 3})).json()
    return wait_status(server.client, job["id"], ("succeeded",))


@pytest.fixture(scope="module")
def browser():
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, tmp_path):
    """A fresh tab (its own sessionStorage) that gives the token when asked (pg.asked lists the
    questions); page errors fail the test."""
    ctx = browser.new_context(viewport=DESKTOP)
    pg = ctx.new_page()
    pg.set_default_timeout(WAIT_MS)
    errors, pg.asked = [], []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.on("dialog", lambda d: (pg.asked.append(d.message), d.accept(TOKEN)))
    yield pg
    pg.screenshot(path=str(tmp_path / "last.png"), full_page=True)  # for a failure's post-mortem
    ctx.close()
    assert errors == [], errors


def shot(pg, name: str, full: bool = False) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    pg.screenshot(path=str(SHOTS / name), full_page=full)


def open_form(pg, url: str) -> None:
    pg.goto(url + "/#/")
    pg.wait_for_selector("select[name=nose]")


def scale_of(path: str) -> float:
    """The form's display factor of a scene field (from its SI unit)."""
    if path == "numerics.dt":
        return 1e9
    from service.intake.scene_fields import scene_fields
    unit = next(f["unit"] for f in scene_fields()["fields"] if f["path"] == path)
    return SCALE.get(unit, 1.0)


def field(path: str) -> str:
    """The control of a scene field, by its path (nose and impact_velocity sit at the top)."""
    name = {"projectile.nose": "nose", "projectile.impact_velocity": "impact_velocity"}.get(path, path)
    return f'[name="{name}"]'


def open_section(pg, section: str) -> None:
    pg.evaluate(f"document.querySelector('details[data-section={section}]').open = true")


def submit_form(pg, **values) -> str:
    """Fill the given fields (path=value, in the form's units; "__" for "."), submit, return the new
    job's id from the URL."""
    for key, value in values.items():
        path = key.replace("__", ".")
        if "." in path:
            open_section(pg, path.split(".")[0])
        sel = field(path)
        if pg.eval_on_selector(sel, "e => e.tagName") == "SELECT":
            pg.select_option(sel, str(value))
        else:
            pg.fill(sel, str(value))
    pg.click("button[type=submit]")
    pg.wait_for_url(re.compile(r".*#/jobs/[0-9a-f]{16}$"))
    return pg.url.rsplit("/", 1)[1]


def wait_result(pg) -> None:
    pg.wait_for_selector("#result:not([hidden])")


def no_sideways_scroll(pg) -> int:
    return pg.evaluate("Math.max(document.documentElement.scrollWidth, document.body.scrollWidth)")


def test_the_form_has_every_scene_field_with_unit_and_the_presets_values(server, page):
    open_form(page, server.url)
    tiny_scene = preset("tiny")
    for section, model in SECTIONS.items():
        open_section(page, section)
        for name in model.model_fields:
            path = f"{section}.{name}"
            value = getattr(getattr(tiny_scene, section), name)
            if name == "registration":
                got = [float(page.input_value(f'[name="{path}.{j}"]')) for j in range(2)]
                assert got == list(value), path
                continue
            sel = field(path)
            assert page.locator(sel).count() == 1, path
            if isinstance(value, bool):
                assert page.is_checked(sel) == value, path
            elif isinstance(value, float):  # in mm, µs, g where the SI unit is m, s, kg
                assert float(page.input_value(sel)) == pytest.approx(value * scale_of(path), rel=1e-6), path
            elif value is None:
                assert page.input_value(sel) == "", path
            else:
                assert page.input_value(sel) == str(value), path
    # every control has a name a screen reader reads: its <label>, or an aria-label
    unnamed = page.evaluate("""[...document.querySelectorAll('#job-form input, #job-form select, button')]
        .filter(e => !(e.labels && e.labels.length) && !e.getAttribute('aria-label') && !e.textContent.trim())
        .map(e => e.name || e.id)""")
    assert unnamed == [], unnamed
    # units and ranges from the schema, shown in mm, µs, g, in the label and the hint the input is described by
    assert page.inner_text('label[for="f-plate-thickness"]') == "Thickness (mm)"
    assert page.inner_text('label[for="f-projectile-impact_velocity"]') == "Impact velocity (m/s)"
    assert page.inner_text('label[for="f-material-density"]') == "Density (kg/m³)"
    assert page.inner_text('label[for="f-projectile-mass"]') == "Mass (g)"
    assert page.inner_text('label[for="f-numerics-max_time"]') == "Max time (µs)"

    def hint(path):
        return page.eval_on_selector(field(path), "e => document.getElementById(e.getAttribute('aria-describedby')"
                                                  ".split(' ')[0]).textContent")
    assert hint("plate.thickness").startswith("> 0.1 mm and ≤ 20 mm")
    # hints in words, not Python; the cap's hint gives this service's limit
    assert "empty = horizon factor × dx" in hint("numerics.horizon") and "None" not in hint("numerics.horizon")
    limit = server.client.get("/health").json()["limits"]["max_end_time"]
    assert f"this service runs at most {limit * 1e6:.0f} µs" in hint("numerics.max_time")
    # fields of another nose are hidden
    for nose, shown in (("conical", "cone_angle_deg"), ("blunt", "edge_radius"), ("hemispherical", None)):
        page.select_option("select[name=nose]", nose)
        for name in ("cone_angle_deg", "edge_radius"):
            assert page.is_visible(field(f"projectile.{name}")) == (name == shown), (nose, name)
    # the cost before running: points and steps of this scene, a time range on this service's workers
    est = server.client.post("/estimate", json={"preset": "tiny", "nose": "hemispherical",
                                                "impact_velocity": preset("tiny").projectile.impact_velocity}).json()["estimate"]
    page.wait_for_function(f"document.getElementById('estimate').textContent.startsWith('{est['points']} points')")
    assert f"{est['steps_to_expected_end']:,} steps to the expected end" in page.inner_text("#estimate")
    assert "on this service's workers" in page.inner_text("#estimate")
    # another preset refills the sections with its values; only changed fields are sent, in SI; a preset's
    # value rounded for display (coarse's horizon, 0.0015075000000000002 m) is not a change
    page.select_option("select[name=preset]", "coarse")
    assert float(page.input_value(field("numerics.horizon"))) == pytest.approx(preset("coarse").numerics.horizon * 1e3)
    assert float(page.input_value(field("plate.span_diameter"))) == pytest.approx(40)
    page.click("#request-preview summary")
    assert '"numerics"' not in page.inner_text("#request-curl") and '"plate"' not in page.inner_text("#request-curl")
    page.select_option("select[name=preset]", "tiny")
    page.fill(field("plate.thickness"), "1.5")
    sent = page.inner_text("#request-curl")
    assert '"plate":{"thickness":0.0015}' in sent and '"numerics"' not in sent and '"preset":"tiny"' in sent
    page.click("#reset-form")
    open_section(page, "material")
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, "form.png")
    page.set_viewport_size(PHONE)
    assert no_sideways_scroll(page) <= PHONE["width"]


def test_a_job_from_the_form_shows_its_result_and_keeps_it_in_the_url(server, page):
    open_form(page, server.url)
    job_id = submit_form(page, projectile__nose="blunt", projectile__impact_velocity=160, numerics__snapshots=4)
    api = server.client.get(f"/jobs/{job_id}").json()
    assert api["scene"]["numerics"]["snapshots"] == 4 and api["scene"]["projectile"]["nose"] == "blunt"
    # the view went to the job and its heading has the focus; the 202's estimate is shown
    page.wait_for_function("document.activeElement && document.activeElement.id === 'job-title'")
    assert "points" in page.inner_text("#job-estimate") and "steps to the expected end" in page.inner_text("#job-estimate")
    wait_result(page)
    # the tab says how it ended (a notification too, where the user allowed them)
    page.wait_for_function("document.title.startsWith('✓')")
    # the page and curl send one scene: the same hash, so curl's post is a cache hit
    curl = server.client.post("/jobs", json=tiny("blunt", 160, numerics={"snapshots": 4})).json()
    assert curl["scene_hash"] == api["scene_hash"] and curl["cached"]
    job = wait_status(server.client, job_id, ("succeeded",))
    r = job["result"]
    assert page.inner_text("#job-status").startswith("succeeded")
    assert page.inner_text("#outcome") == r["outcome"].upper()
    head = page.inner_text("#headline")
    assert head == f"v_r = {r['residual_velocity']:.2f} ± {r['residual_velocity_uncertainty']:.2f} m/s"
    assert page.is_hidden("#running") and "simulated ·" not in page.inner_text("#job")  # no running text left
    assert f"Decided at {r['decided_time'] * 1e6:.1f} µs" in page.inner_text("#decided-note")

    # the velocity plot: a marker at the decided time; the cursor there reads that time and speed
    page.wait_for_selector("#velocity-plot svg .marker", state="attached")  # a line 0 px wide: never "visible"
    marker = page.locator("#velocity-plot svg .marker")
    assert float(marker.get_attribute("data-x")) == pytest.approx(r["decided_time"])
    box = marker.bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    readout = page.inner_text("#velocity-plot .readout")
    m = re.fullmatch(r"t = ([\d.]+) µs · velocity ([\d.]+) m/s · contact force (-?[\d.]+) kN", readout)
    assert m, readout
    history = server.client.get(f"/jobs/{job_id}/velocity").json()
    dt_row = history["time"][1] - history["time"][0]
    assert abs(float(m.group(1)) * 1e-6 - r["decided_time"]) <= dt_row
    k = min(range(len(history["time"])), key=lambda i: abs(history["time"][i] - float(m.group(1)) * 1e-6))
    assert float(m.group(2)) == pytest.approx(history["velocity"][k], abs=0.006)
    assert float(m.group(3)) == pytest.approx(history["contact_force"][k] / 1e3, abs=0.006)
    # the velocity axis fits the data (not from 0: a small drop is no flat line); the force on its own axis
    svg = page.locator("#velocity-plot svg")
    y0, y1 = float(svg.get_attribute("data-y0")), float(svg.get_attribute("data-y1"))
    lo, hi = min(history["velocity"]), max(history["velocity"])
    assert y0 <= lo and y1 >= hi and (y1 - y0) < 3 * (hi - lo) + 1, (y0, y1, lo, hi)
    assert page.locator("#velocity-plot svg path.force").count() == 1
    assert "contact force" in page.inner_text("#velocity-plot .legend")
    # its axes are labelled from the served JSON: the engine's labels and units (engine.columns)
    axes = page.eval_on_selector_all("#velocity-plot svg text.axis-label", "ts => ts.map(t => t.textContent)")
    assert sorted(axes) == sorted([f"{column('time').label} (µs)", f"{column('velocity').label} (m/s)",
                                   f"{column('contact_force').label} (kN)"]), axes
    assert column("velocity").unit == "m/s" and "projectile velocity (m/s)" in axes
    # the keyboard moves the same cursor: End reads the last sample
    page.focus("#velocity-plot svg")
    page.keyboard.press("End")
    assert f"velocity {history['velocity'][-1]:.2f} m/s" in page.inner_text("#velocity-plot .readout")
    # the energy ledger, stacked: one area per term, with a legend naming them
    assert page.locator("#energy-plot svg polygon.area").count() == 6
    assert "plastic work" in page.inner_text("#energy-plot .legend")
    page.uncheck("#energy-projectile")  # the sheet's share alone, each term in the colour it had
    assert page.locator("#energy-plot svg polygon.area").count() == 5
    assert "projectile kinetic" not in page.inner_text("#energy-plot .legend")
    assert page.locator("#energy-plot svg polygon.area").first.get_attribute("class") == "area a1"
    page.check("#energy-projectile")
    # the ledger's names and colours are the figures' (service.results.render.LEDGER_STYLE)
    fills = page.eval_on_selector_all("#energy-plot svg polygon.area", "ps => ps.map(p => getComputedStyle(p).fill)")
    names = page.eval_on_selector_all("#energy-plot .legend li", "ls => ls.map(l => l.textContent)")
    expect = list(LEDGER_STYLE.values())
    assert names[:6] == [n for n, _ in expect] == [column(k).label for k in LEDGER_TERMS]

    def rgb(hexcolour):
        return "rgb({}, {}, {})".format(*(int(hexcolour[i:i + 2], 16) for i in (1, 3, 5)))
    assert fills == [rgb(c) for _, c in expect]

    # damage snapshots: the slider moves over time and the image follows
    snaps = server.client.get(f"/jobs/{job_id}/snapshots").json()["snapshots"]
    assert len(snaps) >= 2
    img_loaded = "() => { const i = document.getElementById('snapshot-png'); return i.complete && i.naturalWidth > 0; }"
    page.wait_for_function(img_loaded)
    assert page.get_attribute("#snapshot-png", "src").endswith(f"/snapshots/{len(snaps) - 1}.png")
    def frame_of():  # its size, and its place under the slider (the page may scroll to the focused slider)
        img, bar = page.locator("#snapshot-png").bounding_box(), page.locator("#snapshot-slider").bounding_box()
        return img["width"], img["height"], img["y"] - bar["y"]
    frame = frame_of()
    page.focus("#snapshot-slider")
    page.keyboard.press("Home")
    # the next figure is loaded off-screen, then swapped in: the frame keeps its place and size
    page.wait_for_function("document.getElementById('snapshot-png').getAttribute('src').endsWith('/snapshots/0.png')")
    assert f"t = {snaps[0]['time'] * 1e6:.1f} µs" in page.inner_text("#snapshot-label")
    page.wait_for_function(img_loaded)
    assert frame_of() == frame
    page.keyboard.press("ArrowRight")
    page.wait_for_function("document.getElementById('snapshot-png').getAttribute('src').endsWith('/snapshots/1.png')")
    assert page.get_attribute("#snapshot-files a", "href") == snaps[1]["png"]
    assert frame_of() == frame

    # downloads and the curl line, which gives this job's v_r
    hrefs = page.eval_on_selector_all("#downloads a", "as => as.map(a => a.getAttribute('href'))")
    for tail in ("result.h5", "result.xdmf", "history.csv"):
        assert f"/jobs/{job_id}/{tail}" in hrefs, hrefs
        assert page.request.get(server.url + f"/jobs/{job_id}/{tail}").status == 200, tail
    cmd = shlex.split(page.inner_text("#curl"))
    assert cmd[:2] == ["curl", "-s"] and cmd[-1] == f"{server.url}/jobs/{job_id}/residual-velocity"
    if shutil.which("curl"):
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=30).stdout
    else:  # the same request without the binary
        out = server.client.get(cmd[-1], headers=dict([cmd[cmd.index("-H") + 1].split(": ")])).text
    assert float(out) == r["residual_velocity"]
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, "finished.png")

    # a reload keeps the job; so does the link in a new tab
    page.reload()
    wait_result(page)
    assert page.inner_text("#job-id") == job_id and page.inner_text("#headline") == head
    other = page.context.new_page()
    other.goto(f"{server.url}/#/jobs/{job_id}")
    other.wait_for_selector("#result:not([hidden])")
    assert other.inner_text("#outcome") == r["outcome"].upper()
    other.close()

    # a phone: no sideways scroll, the plots fit
    page.set_viewport_size(PHONE)
    page.wait_for_function(f"document.querySelector('#velocity-plot svg').getBoundingClientRect().width <= {PHONE['width']}")
    assert no_sideways_scroll(page) <= PHONE["width"]
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, "finished-phone.png")

    # the same scene again, changed: the form is filled from the job, the preset's values aside
    page.click("#rerun")
    page.wait_for_url("**/#/")
    page.wait_for_function("document.activeElement && document.activeElement.id === 'new-title'")  # the view moved
    assert page.input_value(field("projectile.nose")) == "blunt" and page.input_value(field("numerics.snapshots")) == "4"
    page.click("#request-preview summary")
    sent = page.inner_text("#request-curl")
    assert '"nose":"blunt"' in sent and '"numerics":{"snapshots":4}' in sent and '"plate"' not in sent


def test_a_server_error_shows_under_the_field_it_names(server, page):
    open_form(page, server.url)
    before = server.client.get("/jobs").json()["total"]
    # the input allows it (min 0.1 mm); the server's bound is strict (> 0.0001 m), shown in the form's mm
    open_section(page, "plate")
    page.fill(field("plate.thickness"), "0.1")
    page.click("button[type=submit]")
    err = page.locator('.field[data-path="plate.thickness"] .field-error')
    err.wait_for(state="visible")
    assert "greater than 0.0001" in err.inner_text() and "allowed: > 0.1 mm" in err.inner_text()
    assert page.get_attribute(field("plate.thickness"), "aria-invalid") == "true"
    assert err.get_attribute("id") in page.get_attribute(field("plate.thickness"), "aria-describedby").split()
    assert "422" in page.inner_text("#form-error")
    # across fields: a projectile wider than the plate's span, which the input alone cannot know
    page.click("#reset-form")
    assert page.is_hidden('.field[data-path="plate.thickness"] .field-error')
    open_section(page, "projectile")
    page.fill(field("projectile.diameter"), "30")
    page.click("button[type=submit]")
    err = page.locator('.field[data-path="projectile.diameter"] .field-error')
    err.wait_for(state="visible")
    assert "plate.span_diameter" in err.inner_text()
    assert page.evaluate("document.activeElement.name") == "projectile.diameter"  # focus goes to the field
    assert server.client.get("/jobs").json()["total"] == before  # nothing was queued
    assert page.url.endswith("#/")


def test_a_running_job_shows_its_progress_and_is_cancelled_from_the_list(server, page):
    open_form(page, server.url)
    # ~5 s of work on one thread: dt 5e-9 s (see svc_helpers.long_job); a distinct speed: no cache hit
    job_id = submit_form(page, projectile__impact_velocity=151.5, numerics__dt="5", numerics__history_points=1000)
    assert server.client.get(f"/jobs/{job_id}").json()["scene"]["numerics"]["dt"] == 5e-9  # 5 ns, sent in SI
    page.wait_for_function("document.getElementById('job-progress').value > 0")  # early: the run is ~5 s
    text = page.inner_text("#job-time")
    assert re.match(r"\d+ % of the expected end · [\d.]+ µs simulated \(at most \d+ µs\) · ", text), text
    card = page.locator(f'.job-card[data-id="{job_id}"]')
    card.locator("progress").wait_for(state="visible")
    # the list polls (1.5 s while a job is active): its card catches up with the running state
    page.wait_for_function(f"/\\d+ %/.test(document.querySelector('.job-card[data-id=\"{job_id}\"] .state').textContent)")
    # v(t) as it grows, from the worker's heartbeat
    page.wait_for_selector("#live-plot svg path.line")
    assert "velocity so far" in page.inner_text("#live-plot .legend")
    shot(page, "running.png")
    card.locator(".cancel-job").focus()
    page.keyboard.press("Enter")
    page.wait_for_function("document.getElementById('job-status').textContent.startsWith('cancelled')")
    assert server.client.get(f"/jobs/{job_id}").json()["status"] == "cancelled"
    assert page.is_hidden("#running") and "Cancelled after" in page.inner_text("#job-error")


def test_jobs_are_opened_and_compared_by_keyboard(server, page):
    ids = [server.client.post("/jobs", json=scene).json()["id"]
           for scene in (tiny("conical", 150.0), tiny("blunt", 160.0, numerics={"snapshots": 4}))]
    for jid in ids:
        assert wait_status(server.client, jid, ("succeeded", "failed"))["status"] == "succeeded"
    open_form(page, server.url)
    for jid in ids:
        pick = page.locator(f'.job-card[data-id="{jid}"] input.pick')
        pick.wait_for()
        page.wait_for_function(f"!document.querySelector('.job-card[data-id=\"{jid}\"] input.pick').disabled")
        pick.focus()
        page.keyboard.press("Space")
    page.focus("#compare-selected")
    page.keyboard.press("Enter")
    page.wait_for_url(re.compile(r".*#/compare/[0-9a-f,]+$"))
    assert sorted(page.url.rsplit("/", 1)[1].split(",")) == sorted(ids)
    page.wait_for_selector("#compare-plot svg")
    assert page.locator("#compare-plot svg path.line").count() == 2
    assert page.locator("#compare-plot .legend li").count() == 2
    rows = page.locator("#compare-table tr")
    assert rows.count() == 3  # a header and one row per job
    for jid in ids:
        v = server.client.get(f"/jobs/{jid}").json()["result"]["residual_velocity"]
        assert f"{v:.2f}" in page.inner_text("#compare-table")
    box = page.locator("#compare-plot svg").bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.6, box["y"] + box["height"] / 2)
    assert len(re.findall(r": [\d.]+ m/s", page.inner_text("#compare-plot .readout"))) == 2  # a value per job
    # past the end of the shorter run (blunt stops at ~16 µs, conical at ~76 µs) the read-out says so
    page.mouse.move(box["x"] + box["width"] * 0.97, box["y"] + box["height"] / 2)
    assert page.inner_text("#compare-plot .readout").count("(its run ended at") == 1
    # the time axis spans the compared runs: first sample to the last of the longer
    hists = [server.client.get(f"/jobs/{jid}/velocity").json()["time"] for jid in ids]
    svg = page.locator("#compare-plot svg")
    assert float(svg.get_attribute("data-x0")) == pytest.approx(min(h[0] for h in hists))
    assert float(svg.get_attribute("data-x1")) == pytest.approx(max(h[-1] for h in hists))
    # the table as CSV, SI units in its header
    with page.expect_download() as got:
        page.click("#compare-csv")
    rows = list(csv.reader(io.StringIO(open(got.value.path(), encoding="utf-8").read())))
    assert rows[0][:3] == ["job_id", "label", "nose"] and "residual_velocity_m_s" in rows[0]
    col = rows[0].index("residual_velocity_m_s")
    assert {r[0]: float(r[col]) for r in rows[1:]} == {
        jid: server.client.get(f"/jobs/{jid}").json()["result"]["residual_velocity"] for jid in ids}
    shot(page, "compare.png")
    page.reload()  # the comparison is in the URL too
    page.wait_for_selector("#compare-plot svg path.line")
    assert page.locator("#compare-plot svg path.line").count() == 2
    # a job opens from the list by its link, with the keyboard
    page.focus(f'.job-card[data-id="{ids[1]}"] a.job-link')
    page.keyboard.press("Enter")
    page.wait_for_url(f"**/#/jobs/{ids[1]}")
    wait_result(page)
    assert page.get_attribute(f'.job-card[data-id="{ids[1]}"] a.job-link', "aria-current") == "page"


def test_an_ensemble_shows_the_spread_of_its_members(server, page):
    open_form(page, server.url)
    # a short cap keeps the two full-plate members to seconds: an undecided ensemble, spread all the same
    job_id = submit_form(page, projectile__nose="conical", projectile__impact_velocity=150, numerics__max_time="30",
                         ensemble=2)
    wait_result(page)
    r = server.client.get(f"/jobs/{job_id}").json()["result"]
    assert r["ensemble"]["members"] == 2
    assert page.is_visible("#ensemble-view") and page.is_hidden("#fields")
    assert page.locator("#spread-plot circle.member").count() == 2
    # no member perforated: the server states no mean or spread (null), and the label makes up none
    assert r["ensemble"]["perforated_members"] == 0 and r["ensemble"]["mean"] is None
    label = page.get_attribute("#spread-plot svg", "aria-label")
    assert label == "Residual velocity of 2 members (0 perforated)", label
    page.wait_for_selector("#members-plot svg")
    assert page.locator("#members-plot svg path.line").count() == 2
    assert page.inner_text("#headline").startswith(f"v_r ≤ {r['residual_velocity']:.2f}")
    assert page.inner_text("#outcome") == "UNDECIDED"
    assert page.locator("#members a").count() == 2


def test_the_plots_are_labelled_from_what_the_server_serves(server, page, finished):
    # /velocity's labels rewritten on the way: a page with a copy of its own would not show these
    def relabel(route):
        response = route.fetch()
        body = response.json()
        body["labels"] = {k: f"served {v}" for k, v in body["labels"].items()}
        route.fulfill(response=response, json=body)
    page.route(re.compile(r".*/jobs/[0-9a-f]{16}/velocity$"), relabel)
    page.goto(f"{server.url}/#/jobs/{finished['id']}")
    wait_result(page)
    page.wait_for_selector("#energy-plot .legend li")
    axes = page.eval_on_selector_all("#velocity-plot svg text.axis-label", "ts => ts.map(t => t.textContent)")
    assert sorted(axes) == sorted([f"served {column('time').label} (µs)", f"served {column('velocity').label} (m/s)",
                                   f"served {column('contact_force').label} (kN)"]), axes
    names = page.eval_on_selector_all("#energy-plot .legend li", "ls => ls.map(l => l.textContent)")
    assert names[:6] == [f"served {column(k).label}" for k in LEDGER_TERMS], names


def test_an_undecided_job_says_so_in_large_type(server, page):
    open_form(page, server.url)
    submit_form(page, projectile__nose="hemispherical", projectile__impact_velocity=150, numerics__max_time="20")
    wait_result(page)
    assert page.inner_text("#outcome") == "UNDECIDED"
    assert page.inner_text("#headline").startswith("v_r ≤ ")
    assert "undecided" in page.inner_text("#warnings") and "UNDECIDED" in page.inner_text("#summary")
    assert page.locator("#velocity-plot svg .marker").count() == 0  # nothing was decided


def test_a_rebound_at_the_limit_says_the_outcome_is_uncertain(server, page):
    # tiny at 40 m/s rebounds on the symmetric lattice while a shifted one perforates (docs/results.md)
    open_form(page, server.url)
    job_id = submit_form(page, projectile__nose="hemispherical", projectile__impact_velocity=40)
    wait_result(page)
    r = server.client.get(f"/jobs/{job_id}").json()["result"]
    assert r["outcome"] == "rebounded" and r["outcome_confidence"] == "low" and r["rebound_velocity"] < 0
    assert page.inner_text("#outcome") == "REBOUNDED"
    assert "outcome uncertain, run an ensemble" in page.inner_text("#summary")
    assert "moving back" in page.inner_text("#summary")
    assert "outcome uncertain: run an ensemble" in page.inner_text("#warnings")


def test_the_dark_scheme_and_the_phone_form(server, browser, finished):
    ctx = browser.new_context(viewport=PHONE, color_scheme="dark")
    pg = ctx.new_page()
    open_form(pg, server.url)
    for section in SECTIONS:
        open_section(pg, section)
    bg = pg.evaluate("getComputedStyle(document.body).backgroundColor")
    assert sum(int(x) for x in re.findall(r"\d+", bg)[:3]) < 150, bg  # a dark background
    assert no_sideways_scroll(pg) <= PHONE["width"]
    shot(pg, "form-phone-dark.png")
    # a finished job: the snapshot figures come in the dark scheme too
    pg.set_viewport_size(DESKTOP)
    pg.goto(f"{server.url}/#/jobs/{finished['id']}")
    pg.wait_for_function("(document.getElementById('snapshot-png').getAttribute('src') || '').endsWith('?scheme=dark')")
    pg.wait_for_function("document.getElementById('snapshot-png').naturalWidth > 0")
    assert pg.request.get(server.url + pg.get_attribute("#snapshot-png", "src")).status == 200
    pg.evaluate("document.getElementById('snapshot-slider').scrollIntoView({block: 'center'})")
    shot(pg, "finished-dark.png")
    ctx.close()


def test_on_a_phone_the_view_moves_to_the_job_and_back(server, browser, finished):
    """Submit and every route change scroll to the view and focus its heading: on a phone the list
    sits below the form, and the job (its progress bar) must not stay off-screen."""
    ctx = browser.new_context(viewport=PHONE)
    pg = ctx.new_page()
    pg.on("dialog", lambda d: d.accept(TOKEN))
    open_form(pg, server.url)
    pg.evaluate("document.getElementById('recent').scrollIntoView()")  # the user is down in the list

    def focused_and_on_screen(heading):
        pg.wait_for_function(f"document.activeElement && document.activeElement.id === '{heading}'")
        top = pg.evaluate(f"document.getElementById('{heading}').getBoundingClientRect().top")
        assert -2 <= top < PHONE["height"] / 2, (heading, top)  # at the top, give or take a sub-pixel
    pg.select_option("select[name=nose]", "hemispherical")
    pg.fill(field("impact_velocity"), "155")
    open_section(pg, "numerics")
    pg.fill(field("numerics.snapshots"), "3")
    pg.click("button[type=submit]")  # the finished fixture's scene: a cache hit, at once
    pg.wait_for_url(re.compile(r".*#/jobs/[0-9a-f]{16}$"))
    focused_and_on_screen("job-title")
    pg.evaluate("document.getElementById('recent').scrollIntoView()")
    pg.click(f'.job-card[data-id="{finished["id"]}"] a.job-link')
    focused_and_on_screen("job-title")
    pg.click("header nav >> text=New job")
    focused_and_on_screen("new-title")
    ctx.close()


def test_a_scene_far_beyond_the_presets_asks_first(server, browser):
    ctx = browser.new_context(viewport=DESKTOP)
    pg = ctx.new_page()
    asked = []
    pg.on("dialog", lambda d: (asked.append(d.message), d.dismiss()))  # "no"
    open_form(pg, server.url)
    before = server.client.get("/jobs").json()["total"]
    open_section(pg, "plate")
    pg.fill(field("plate.span_diameter"), "150")  # 150 mm on tiny: about 45 times its points
    pg.wait_for_function("document.getElementById('estimate').classList.contains('warn')")
    assert "times those of the tiny preset" in pg.inner_text("#estimate")
    pg.click("button[type=submit]")
    pg.wait_for_function("!document.getElementById('submit').disabled")
    assert len(asked) == 1 and "far beyond the presets" in asked[0]
    assert server.client.get("/jobs").json()["total"] == before and pg.url.endswith("#/")  # nothing sent
    ctx.close()


def test_the_job_list_has_labels_times_search_paging_and_delete(server, page, finished):
    # a label given in the form is shown with the job; the same scene again is a cache hit (at once)
    open_form(page, server.url)
    page.fill("#f-label", "plate B7, first shot")
    job_id = submit_form(page, projectile__nose="hemispherical", projectile__impact_velocity=155, numerics__snapshots=3)
    page.wait_for_function("document.getElementById('job-label').textContent === 'plate B7, first shot'")
    assert server.client.get(f"/jobs/{job_id}").json()["label"] == "plate B7, first shot"
    for k in range(21):  # past the newest 20
        server.client.post("/jobs", json={**tiny("hemispherical", 155.0, numerics={"snapshots": 3}), "label": f"batch {k}"})
    total = server.client.get("/jobs").json()["total"]
    page.click("#refresh")
    page.wait_for_function("document.querySelectorAll('#jobs .job-card').length === 20")
    assert page.inner_text("#job-count") == f"20 of {total} jobs"
    card = page.locator(".job-card").first
    assert re.search(r"submitted \d{4}-\d\d-\d\d \d\d:\d\d:\d\d", card.inner_text()), card.inner_text()
    page.click("#more-jobs")
    page.wait_for_function(f"document.querySelectorAll('#jobs .job-card').length === {min(total, 40)}")
    # the search is the server's (label, id, nose, preset)
    page.fill("#job-filter", "batch 7")
    page.wait_for_function("document.querySelectorAll('#jobs .job-card').length === 1")
    only = page.locator(".job-card").first
    assert only.locator(".label").inner_text() == "batch 7" and "matching “batch 7”" in page.inner_text("#job-count")
    gone = only.get_attribute("data-id")
    only.locator(".delete-job").click()  # confirmed (and the token given) by the page fixture
    page.wait_for_function("document.querySelectorAll('#jobs .job-card').length === 0")
    assert server.client.get(f"/jobs/{gone}").status_code == 404
    assert page.inner_text("#jobs") == "No job matches."


def test_the_api_docs_render_with_no_network(server, browser):
    ctx = browser.new_context(viewport=DESKTOP)
    outside = []

    def only_local(route):  # anything not from this service is refused and noted
        if route.request.url.startswith(server.url):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()
    ctx.route("**/*", only_local)
    pg = ctx.new_page()
    pg.goto(server.url + "/")
    pg.click("text=API docs")
    pg.wait_for_url("**/docs")
    pg.wait_for_selector(".opblock-summary-path[data-path='/jobs/{job_id}/history.csv']", timeout=60_000)
    assert pg.locator(".opblock").count() > 10
    assert outside == [], outside
    ctx.close()


def test_the_page_asks_for_the_token_once_and_sends_it_on_writes(server, page):
    open_form(page, server.url)
    job_id = submit_form(page, projectile__impact_velocity=152.5, numerics__dt="5", numerics__history_points=1000)
    assert server.client.get(f"/jobs/{job_id}").json()["status"] in ("queued", "running")
    assert len(page.asked) == 1 and "token" in page.asked[0]
    assert page.evaluate("sessionStorage.getItem('pdimpact-token')") == TOKEN
    assert page.is_visible("#token-state")
    page.wait_for_selector("#cancel:not([hidden])")
    page.click("#cancel")  # sends the kept token: no second question
    page.wait_for_function("document.getElementById('job-status').textContent.startsWith('cancelled')")
    assert server.client.get(f"/jobs/{job_id}").json()["status"] == "cancelled" and len(page.asked) == 1
    # reads never need it: another tab without the token sees the job
    assert httpx.get(f"{server.url}/jobs/{job_id}").status_code == 200
