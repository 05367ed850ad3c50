"""``uvms log report``: one self-contained HTML page for a run or a campaign folder, to
open offline in any browser: the summary's figures as a table, the plots (embedded PNG),
the mission's or the monitor's events, and the scenario.

The page has no external asset and one short script, which marks in the page's title
whether every figure decoded (``report: N figures rendered``) for a headless check.
"""

from __future__ import annotations

import base64
import html
import json
import tempfile
from pathlib import Path

from uvms.run_log import CampaignLog, RunLog, open_run

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; font-size: 0.85em; } td, th { border: 1px solid #ddd; padding: 2px 8px; }
th { background: #f4f4f4; text-align: left; } td.num { text-align: right; font-family: monospace; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.5em 0; }
pre { background: #f8f8f8; padding: 1em; overflow-x: auto; font-size: 0.8em; }
.warn { background: #fff3cd; padding: 0.6em 1em; border-left: 4px solid #e0a800; }
"""

SCRIPT = """
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.title = 'report: ' + ok + ' of ' + imgs.length + ' figures rendered';
});
"""


def _e(x) -> str:
    return html.escape(str(x))


def _scalars_table(d: dict) -> list:
    from sims.outputs import summary_scalars

    rows = []
    for k, v in summary_scalars(d).items():
        cls = ' class="num"' if isinstance(v, int | float) and not isinstance(v, bool) else ""
        shown = f"{v:.6g}" if isinstance(v, float) else v
        rows.append(f"<tr><th>{_e(k)}</th><td{cls}>{_e(shown)}</td></tr>")
    return rows


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img alt="{_e(path.stem)}" src="data:image/png;base64,{data}">'


def _events(run: RunLog) -> str:
    for topic in ("/mission/events", "/monitor/events"):
        if topic in run.topics:
            df = run.table(topic)
            return f"<h2>Events ({_e(topic)})</h2>" + df.to_html(max_rows=400, border=0)
    return ""


def _run_page(run: RunLog) -> tuple[str, list[str]]:
    from sims.log_plots import plot_run

    parts = []
    if run.truncated:
        parts.append(f'<p class="warn">{_e(run.describe()["note"])}</p>')
    parts.append(
        "<h2>Summary</h2><table>" + "".join(_scalars_table(run.summary or {})) + "</table>"
    )
    with tempfile.TemporaryDirectory() as d:
        made = plot_run(run.path, d)
        parts.append("<h2>Figures</h2>" + "".join(_img(Path(d) / m) for m in made))
    parts.append(_events(run))
    topics = "".join(
        f"<tr><th>{_e(t)}</th><td class='num'>{n}</td></tr>" for t, n in sorted(run.topics.items())
    )
    parts.append(f"<h2>Topics</h2><table>{topics}</table>")
    scenario = run.scenario or {}
    text = (
        scenario.get("yaml")
        if isinstance(scenario.get("yaml"), str)
        else json.dumps(scenario, indent=2)
    )
    parts.append(f"<h2>Scenario</h2><pre>{_e(text)}</pre>")
    return "".join(parts), made


def _campaign_page(camp: CampaignLog) -> tuple[str, list[str]]:
    s = camp.summary
    parts = ["<h2>Aggregate</h2><table>" + "".join(_scalars_table(s)) + "</table>"]
    fails = s.get("failures") or {}
    if fails:
        items = "".join(
            f"<li>{_e(k)}: trials {_e(', '.join(map(str, v)))}</li>" for k, v in fails.items()
        )
        parts.append(f"<h2>Failures by final state</h2><ul>{items}</ul>")
    png = camp.path / "campaign.png"
    made = []
    if png.is_file():
        parts.append("<h2>Figures</h2>" + _img(png))
        made.append(png.name)
    trials = camp.trials()
    keep = [c for c in trials.columns if c.startswith("param.") or c in ("outcome", "state")]
    keep += [m for m in (s.get("metrics") or {}) if m in trials.columns]
    parts.append(
        "<h2>Trials</h2>" + trials[keep].to_html(max_rows=1000, border=0, float_format="%.4g")
    )
    parts.append(f"<h2>Scenario</h2><pre>{_e(camp.scenario or '')}</pre>")
    return "".join(parts), made


def write_report(path, out) -> dict:
    """Write the page for the run or campaign at ``path`` to the file ``out``."""
    item = open_run(path)
    body, figures = _campaign_page(item) if isinstance(item, CampaignLog) else _run_page(item)
    title = f"uvms: {Path(path)}"
    page = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{_e(title)}</title>"
        f"<style>{STYLE}</style><script>{SCRIPT}</script></head>"
        f"<body><h1>{_e(title)}</h1>{body}</body></html>"
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page)
    return {"out": str(out), "figures": figures, "bytes": len(page)}
