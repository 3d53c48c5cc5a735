"""Make docs/notebook.png: cells of examples/quickstart.ipynb, executed, as a notebook shows them.

    PYTHONPATH=src python docs/notebook_picture.py [--out docs/notebook.png]

Runs the notebook with nbclient, lays the chosen cells out in a plain notebook-like page (code,
then its rich outputs: HTML where an object has it, else its PNG) and photographs the page with
Debian's Chromium (/usr/bin/chromium; never a download).
"""

from __future__ import annotations

import argparse
import html
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# the cells to show: where each kind of object displays itself
SHOW = ("rgbn\n", "true_light\n", "sketch.show(rgbn)", "res = rgbnwarp.warp(rgbn, sketch)")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main():
    import nbformat
    from nbclient import NotebookClient
    from playwright.sync_api import sync_playwright

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "docs" / "notebook.png"))
    args = ap.parse_args()
    nb = nbformat.read(REPO / "examples" / "quickstart.ipynb", as_version=4)
    NotebookClient(nb, timeout=None, kernel_name="python3",
                   resources={"metadata": {"path": str(REPO / "examples")}}).execute()
    parts = []
    for cell in nb.cells:
        if cell.cell_type != "code" or not any(cell.source.endswith(s.strip()) or cell.source.startswith(s)
                                               for s in SHOW):
            continue
        lines = cell.source.splitlines()
        code = cell.source if len(lines) <= 3 else "...  # (drawing the curves: see the notebook)\n" + lines[-1]
        parts.append(f"<div class='in'><span>In [{cell.execution_count}]:</span>"
                     f"<pre>{html.escape(code)}</pre></div>")
        for out in cell.outputs:
            data = out.get("data", {})
            if "text/html" in data:
                parts.append(f"<div class='out'>{data['text/html']}</div>")
            elif "image/png" in data:
                parts.append(f"<div class='out'><img src='data:image/png;base64,{data['image/png']}'></div>")
    page = ("<!doctype html><html><head><style>body{font:14px system-ui;margin:16px;width:1060px}"
            ".in{display:flex;gap:8px;margin-top:10px}.in span{color:#307fc1;font:13px monospace;"
            "width:60px}.in pre{margin:0;background:#f5f5f5;padding:6px 8px;flex:1;font-size:12px}"
            ".out{margin:6px 0 6px 68px}.out table{border-collapse:collapse}.out th,.out td"
            "{padding:1px 8px 1px 0}</style></head><body>" + "".join(parts) + "</body></html>")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        tab = browser.new_page(viewport={"width": 1100, "height": 800})
        tab.set_content(page)
        tab.screenshot(path=args.out, full_page=True)
        browser.close()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
