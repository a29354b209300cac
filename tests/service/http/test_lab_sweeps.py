"""The lab page's sweeps (issue 18) in a real headless Chromium against a real `pdimpact serve` with
one worker and tiny plates: a sweep of 2 noses x 2 speeds from the form to its final curve (the table's
values are GET /sweeps/{id}'s, a marker per point, the CSV and PNG links, a point's link to its member
job, delete), a refining sweep from the form (every field it shows sent, the rounds shown), a bad
speed spec's error under its field, two sweeps compared on one plot (light and
dark), and a running sweep cancelled. The screenshots docs/screenshots/sweep*.png are taken here, as
test_lab_page.py takes the others."""
from __future__ import annotations

import re

import httpx
import pytest
from svc_helpers import LiveServer, wait_until
from test_lab_page import ARGS, CHROMIUM, DESKTOP, PHONE, WAIT_MS, shot

playwright = pytest.importorskip("playwright.sync_api")

SWEEP_S = 240.0  # a tiny sweep, with the kernels' first compile on a cold cache


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lab-sweeps")
    s = LiveServer(tmp / "data", 1, tmp / "server.log").start()
    yield s
    s.shutdown()


@pytest.fixture(scope="module")
def browser():
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, tmp_path):
    ctx = browser.new_context(viewport=DESKTOP)
    pg = ctx.new_page()
    pg.set_default_timeout(WAIT_MS)
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.on("dialog", lambda d: d.accept())  # the delete's confirmation
    yield pg
    pg.screenshot(path=str(tmp_path / "last.png"), full_page=True)
    ctx.close()
    assert errors == [], errors


def wait_sweep(client: httpx.Client, sid: str) -> dict:
    def ended():
        s = client.get(f"/sweeps/{sid}").json()
        by = s["members_by_status"]  # every member ended (a sweep is final only once all succeeded)
        return s if s["status"] in ("succeeded", "failed", "cancelled") and not by["queued"] and not by["running"] else None
    return wait_until(ended, SWEEP_S, f"sweep {sid} to end", interval=0.2)


def open_sweeps(pg, url: str) -> None:
    pg.goto(url + "/#/sweeps")
    pg.wait_for_selector("#sw-noses input[value=blunt]")


def choose_noses(pg, noses) -> None:
    for box in pg.locator("#sw-noses input").all():
        box.set_checked(box.get_attribute("value") in noses)


def test_a_sweep_from_the_form_shows_its_curve_table_and_links(server, page):
    open_sweeps(page, server.url)
    # refinement is off until asked: its tolerance and budget hidden and not sent
    assert not page.is_checked("#sw-refine") and page.is_hidden("#sw-tolerance") and page.is_hidden("#sw-budget")
    sent = []
    page.on("request", lambda r: sent.append(r.post_data_json) if r.method == "POST" and r.url.endswith("/sweeps") else None)
    # every control has a name a screen reader reads
    unnamed = page.evaluate("""[...document.querySelectorAll('#sweep-form input, #sweep-form select')]
        .filter(e => !(e.labels && e.labels.length) && !e.getAttribute('aria-label')).map(e => e.id)""")
    assert unnamed == [], unnamed
    presets = server.client.get("/presets").json()["presets"]
    assert page.eval_on_selector_all("#sw-preset option", "os => os.map(o => o.value)") == list(presets)
    choose_noses(page, ("hemispherical", "blunt"))
    page.fill("#sw-velocities", "30, 150")
    page.select_option("#sw-preset", "tiny")
    page.fill("#sw-label", "browser sweep")
    page.click("#sweep-submit")
    page.wait_for_url(re.compile(r".*#/sweeps/[0-9a-f]{16}$"))
    sid = page.url.rsplit("/", 1)[1]
    assert sent == [{"noses": ["hemispherical", "blunt"], "velocities": [30, 150], "preset": "tiny",
                     "label": "browser sweep"}]  # runs per point 1: the server's default, left out
    doc = wait_sweep(server.client, sid)
    assert doc["status"] == "succeeded" and doc["label"] == "browser sweep"
    assert doc["plan"]["speeds"] == [30.0, 150.0] and doc["plan"]["noses"] == ["hemispherical", "blunt"]
    page.wait_for_function("document.getElementById('sweep-status').textContent === 'succeeded'", timeout=30_000)
    assert page.is_hidden("#sweep-running") and page.is_hidden("#sweep-cancel") and page.is_visible("#sweep-delete")

    # the table: a row per nose and speed, each value the server's
    points = [(n, p) for n, nose in doc["noses"].items() for p in nose["curve"]]
    assert len(points) == 4
    rows = page.locator("#sweep-table tr[data-nose]")
    assert rows.count() == 4
    jobs_of = {(p["nose"], p["impact_velocity"]): p["jobs"] for p in doc["point_jobs"]}
    for nose, p in points:
        row = page.locator(f'#sweep-table tr[data-nose="{nose}"][data-v="{p["impact_velocity"]:g}"]')
        cells = [c.strip() for c in row.locator("td").all_inner_texts()]
        lo, hi = p["perforation_interval"]
        u = p["residual_velocity_uncertainty"]
        assert cells[:8] == [nose, f'{p["impact_velocity"]:g}', p["outcome"] if p["decided"] else "UNDECIDED",
                             f'{p["perforation_probability"]:.2f}', f"{lo:.2f} to {hi:.2f}", f'{p["residual_velocity"]:.2f}',
                             "none" if u is None else f"{u:.2f}", "yes" if p["decided"] else "no"], (nose, p["impact_velocity"])
        links = row.locator("a.point-job")
        assert [a.get_attribute("href") for a in links.all()] == [f"#/jobs/{j}" for j in jobs_of[(nose, p["impact_velocity"])]]
    # the plot: a marker per point (v_r and P), a V50 line per nose with a V50, on axes in the sweep's units
    plot = page.locator("#sweep-plot svg")
    assert plot.locator("circle.pt").count() == 4
    assert plot.locator("circle.ppt").count() == 4
    with_v50 = [n for n, nose in doc["noses"].items() if nose["ballistic_limit"]["v50"] is not None]
    assert plot.locator("line.v50").count() == 2 * len(with_v50)  # in both panels
    assert f'impact velocity ({doc["units"]["speed"]})' in plot.text_content()
    for nose in with_v50:
        v50 = doc["noses"][nose]["ballistic_limit"]["v50"]
        assert f"V50 {v50:.1f}" in page.inner_text(f'#sweep-limits li[data-nose="{nose}"]')
    # the downloads: the CSV is text/csv, the PNG a PNG
    csv_href = page.get_attribute("#sweep-csv", "href")
    r = server.client.get(csv_href)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert len(r.text.strip().splitlines()) == 1 + 4
    r = server.client.get(page.get_attribute("#sweep-png", "href"))
    assert r.headers["content-type"] == "image/png" and r.content[:4] == b"\x89PNG"
    shot(page, "sweep.png", full=True)
    # a reload keeps the view; on a phone the page does not scroll sideways (the table scrolls in its box)
    page.set_viewport_size(PHONE)
    page.reload()
    page.wait_for_selector("#sweep-plot svg circle.pt")
    assert page.evaluate("Math.max(document.documentElement.scrollWidth, document.body.scrollWidth)") <= PHONE["width"]
    assert page.locator("#sweep-plot svg circle.pt").count() == 4
    page.set_viewport_size(DESKTOP)
    # a point's link opens its member job in the job view, by keyboard
    nose, p = points[-1]
    member = jobs_of[(nose, p["impact_velocity"])][0]
    page.focus(f'#sweep-table tr[data-nose="{nose}"][data-v="{p["impact_velocity"]:g}"] a.point-job')
    page.keyboard.press("Enter")
    page.wait_for_url(f"**/#/jobs/{member}")
    page.wait_for_selector("#result:not([hidden])")
    assert page.inner_text("#job-id") == member
    assert f'{p["residual_velocity"]:.2f}' in page.inner_text("#headline")
    # back on the sweep, delete it: its members go with it
    page.go_back()
    page.wait_for_selector("#sweep-delete:not([hidden])")
    page.click("#sweep-delete")
    page.wait_for_url(re.compile(r".*#/sweeps$"))
    assert server.client.get(f"/sweeps/{sid}").status_code == 404
    assert server.client.get(f"/jobs/{member}").status_code == 404


def test_a_bad_speed_spec_shows_the_error_under_its_field(server, page):
    open_sweeps(page, server.url)
    choose_noses(page, ("blunt",))
    page.fill("#sw-velocities", "30:x")
    page.click("#sweep-submit")
    page.wait_for_selector("#sw-velocities-error:not([hidden])")
    want = server.client.post("/sweeps", json={"noses": ["blunt"], "velocities": "30:x", "preset": "tiny"}).json()
    assert want["status"] == 422
    message = next(e["message"] for e in want["errors"] if e["field"] == "velocities")
    assert message in page.inner_text("#sw-velocities-error")
    assert page.get_attribute("#sw-velocities", "aria-invalid") == "true"
    assert page.evaluate("document.activeElement.id") == "sw-velocities"  # the focus goes to the field to fix
    assert "Invalid sweep (422)" in page.inner_text("#sweep-form-error")
    assert page.url.endswith("#/sweeps")  # nothing was started
    shot(page, "sweep-form.png")
    # no nose: the server's error under the noses
    choose_noses(page, ())
    page.fill("#sw-velocities", "30")
    page.click("#sweep-submit")
    page.wait_for_selector("#sw-noses-error:not([hidden])")
    assert page.is_hidden("#sw-velocities-error")


def test_a_refining_sweep_from_the_form_sends_every_field_and_shows_its_rounds(server, page):
    open_sweeps(page, server.url)
    choose_noses(page, ("hemispherical",))
    page.fill("#sw-velocities", "30, 60")
    page.select_option("#sw-preset", "tiny")
    page.fill("#sw-ensemble", "2")
    page.fill("#sw-label", "refined in the browser")
    page.check("#sw-refine")
    assert page.is_visible("#sw-tolerance") and page.is_visible("#sw-budget")
    # a tolerance out of range: the server's error under its field, the range with it
    page.fill("#sw-tolerance", "0")
    page.click("#sweep-submit")
    page.wait_for_selector("#sw-tolerance-error:not([hidden])")
    assert "greater than 0" in page.inner_text("#sw-tolerance-error") and "le 1500" in page.inner_text("#sw-tolerance-error")
    assert page.evaluate("document.activeElement.id") == "sw-tolerance" and page.url.endswith("#/sweeps")
    sent = []
    page.on("request", lambda r: sent.append(r.post_data_json) if r.method == "POST" and r.url.endswith("/sweeps") else None)
    page.fill("#sw-tolerance", "2")
    page.fill("#sw-budget", "2")
    page.click("#sweep-submit")
    page.wait_for_url(re.compile(r".*#/sweeps/[0-9a-f]{16}$"))
    assert sent == [{"noses": ["hemispherical"], "velocities": [30, 60], "preset": "tiny", "ensemble": 2,
                     "label": "refined in the browser", "refine_limit": True, "tolerance": 2, "budget": 2}]
    sid = page.url.rsplit("/", 1)[1]
    doc = wait_sweep(server.client, sid)
    assert doc["status"] == "succeeded" and doc["members"] == 6 and doc["refinement_budget_left"] == 0
    page.wait_for_function("document.getElementById('sweep-status').textContent === 'succeeded'", timeout=30_000)
    (step,) = doc["noses"]["hemispherical"]["refinement"]["added"]  # one point of 2 members: the budget
    text = page.inner_text("#sweep-refinement")
    assert "stopped: the refinement budget is spent" in text and f"hemispherical: {step['added']:g} m/s added" in text
    assert "refined to 2 m/s, up to 2 runs" in page.inner_text("#sweep-plan")
    assert page.locator("#sweep-table tr[data-nose]:not(.pending)").count() == 3  # the added point on the table


def test_two_sweeps_are_compared_on_one_plot(server, page):
    bodies = [{"noses": ["hemispherical", "blunt"], "velocities": [30, 150], "preset": "tiny", "label": "first"},
              {"noses": ["hemispherical"], "velocities": "30:150:40", "preset": "tiny", "label": "second"}]
    ids = [server.client.post("/sweeps", json=b).json()["id"] for b in bodies]
    docs = [wait_sweep(server.client, sid) for sid in ids]
    assert [d["status"] for d in docs] == ["succeeded", "succeeded"]
    open_sweeps(page, server.url)
    for sid in ids:
        pick = page.locator(f'#sweep-list li[data-id="{sid}"] input.pick')
        pick.focus()
        page.keyboard.press("Space")
    page.focus("#sweep-compare-selected")
    page.keyboard.press("Enter")
    page.wait_for_url(re.compile(r".*#/sweeps/compare/[0-9a-f,]+$"))
    assert sorted(page.url.rsplit("/", 1)[1].split(",")) == sorted(ids)
    page.wait_for_selector("#sweep-compare-plot svg")
    plot = page.locator("#sweep-compare-plot svg")
    n = [sum(len(nose["curve"]) for nose in d["noses"].values()) for d in docs]
    by_id = dict(zip(ids, n))
    order = page.url.rsplit("/", 1)[1].split(",")
    assert plot.locator("circle.pt").count() == sum(n)
    assert plot.locator("circle.pt.hollow").count() == by_id[order[1]]  # the second sweep's points are hollow
    # the Recht-Ipson fit of each nose that has one
    fitted = sum(nose["recht_ipson"]["fitted"] for d in docs for nose in d["noses"].values())
    assert fitted >= 1 and plot.locator("path.fit").count() == fitted
    assert page.locator("#sweep-compare-plot .legend li").count() == 3 + 1  # three curves and the V50 key
    text = page.inner_text("#sweep-compare-limits")
    assert "1. " in text and "2. " in text
    shot(page, "sweep-compare.png", full=True)
    # the dark scheme draws the same, on a dark background; the comparison is in the URL
    ctx = page.context.browser.new_context(viewport=DESKTOP, color_scheme="dark")
    dark = ctx.new_page()
    dark.goto(page.url)
    dark.wait_for_selector("#sweep-compare-plot svg circle.pt")
    assert dark.locator("#sweep-compare-plot svg circle.pt").count() == sum(n)
    bg = dark.evaluate("getComputedStyle(document.body).backgroundColor")
    assert sum(int(x) for x in re.findall(r"\d+", bg)[:3]) < 150, bg
    tick = dark.eval_on_selector("#sweep-compare-plot svg text.tick", "e => getComputedStyle(e).fill")
    assert sum(int(x) for x in re.findall(r"\d+", tick)[:3]) > 300, tick  # light ticks on the dark ground
    shot(dark, "sweep-compare-dark.png", full=True)
    ctx.close()


def test_a_running_sweep_shows_its_progress_and_is_cancelled(server, page):
    # runs of about 5 s each on one thread: the sweep is still running when the page cancels it
    body = {"noses": ["conical"], "velocities": "100:150:10", "preset": "tiny", "numerics": {"dt": 5e-9, "history_points": 1000}}
    sid = server.client.post("/sweeps", json=body).json()["id"]
    page.goto(f"{server.url}/#/sweeps/{sid}")
    page.wait_for_selector("#sweep-cancel:not([hidden])")
    assert page.is_visible("#sweep-progress") and "of 6 points done" in page.inner_text("#sweep-state")
    assert page.is_hidden("#sweep-delete")
    page.click("#sweep-cancel")
    page.wait_for_function("document.getElementById('sweep-status').textContent === 'cancelled'")
    doc = wait_sweep(server.client, sid)
    assert doc["status"] == "cancelled"
    # the points done stay, in the table and on the plot; Cancel gives way to Delete
    done = sum(len(n["curve"]) for n in doc["noses"].values())
    page.wait_for_selector("#sweep-delete:not([hidden])")
    assert page.locator("#sweep-table tr[data-nose]:not(.pending)").count() == done
    assert page.locator("#sweep-plot svg circle.pt").count() == done
    assert "Cancelled" in page.inner_text("#sweep-error")
    assert page.is_hidden("#sweep-cancel")


def test_a_point_a_guard_stopped_shows_as_no_shot_not_as_running(server, page):
    # tiny hemispherical with a 1e-3 energy guard: 40 m/s is stopped, 150 m/s runs (tests/engine/test_sweep.py)
    body = {"noses": ["hemispherical"], "velocities": [40, 150], "preset": "tiny",
            "numerics": {"max_energy_error": 1e-3}}
    sid = server.client.post("/sweeps", json=body).json()["id"]
    doc = wait_sweep(server.client, sid)
    assert doc["status"] == "succeeded" and len(doc["failed_runs"]) == 1  # the case under test
    page.goto(f"{server.url}/#/sweeps/{sid}")
    row = page.locator('#sweep-table tr.no-shot[data-v="40"]')
    row.wait_for()
    assert "no shot: stopped by a guard" in row.inner_text()
    assert page.locator("#sweep-table tr[data-nose]:not(.pending)").count() == 1  # 150 m/s on the curve
    assert "stopped by a guard are no shots" in page.inner_text("#sweep-warnings")
