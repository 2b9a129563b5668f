"""
Draw docs/view.png: what the shipped Foxglove layout shows, made here without the Foxglove app.

Runs ``base_node`` (config/base.yaml), ``trajectory_node`` (config/figure_eight.yaml) and
``view`` on a ROS domain of its own, bundles ``test/js/picture/page.js`` (the
``@foxglove/ws-protocol`` client, ``@foxglove/rosmsg2-serialization`` for the CDR) with esbuild,
serves it on 127.0.0.1 and opens it in headless Chromium (puppeteer-core), which subscribes to
every channel of the view, draws the layout's panels from them for ``--seconds`` of data and is
saved as the picture::

    python tools/view_picture.py -o docs/view.png

Needs node, npm (``npm ci`` in test/js, dev packages included) and chromium
(``apt-get install chromium``).
"""

import argparse
import functools
import http.server
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading

REPO = Path(__file__).resolve().parents[1]
JS = REPO / 'test' / 'js'


def main() -> int:
    """Run the nodes and the view, draw the page, save the screenshot."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('-o', '--output', default=str(REPO / 'docs' / 'view.png'))
    parser.add_argument('--seconds', type=float, default=24.0)
    parser.add_argument('--chromium', default=shutil.which('chromium') or '/usr/bin/chromium')
    args = parser.parse_args()
    sys.path.insert(0, str(REPO))
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine
    pin_to_this_machine(os.environ)
    domain, lock = claim_domain()
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    if not (JS / 'node_modules' / 'puppeteer-core').is_dir():
        subprocess.run(['npm', 'ci', '--no-audit', '--no-fund'], cwd=JS, check=True)
    children = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            shutil.copy(JS / 'picture' / 'index.html', tmp)
            subprocess.run(['npx', 'esbuild', 'picture/page.js', '--bundle', '--format=iife',
                            f'--outfile={tmp}/page.bundle.js'], cwd=JS, check=True)
            children.append(subprocess.Popen(
                ['base_node', '--ros-args', '--params-file', str(REPO / 'config' / 'base.yaml')]))
            children.append(subprocess.Popen(
                ['trajectory_node', '--ros-args', '--params-file',
                 str(REPO / 'config' / 'figure_eight.yaml')]))
            view = subprocess.Popen([sys.executable, '-m', 'diffdrive_ros.tools.view',
                                     '--port', '0'], stderr=subprocess.PIPE, text=True)
            children.append(view)
            url = None
            for line in view.stderr:
                sys.stderr.write(line)
                match = re.search(r'serving on (ws://[0-9.]+:\d+)', line)
                if match:
                    url = match.group(1)
                    break
            threading.Thread(target=lambda: [None for _ in view.stderr], daemon=True).start()
            handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=tmp)
            httpd = http.server.ThreadingHTTPServer(('127.0.0.1', 0), handler)
            threading.Thread(target=httpd.serve_forever, daemon=True).start()
            page = (f'http://127.0.0.1:{httpd.server_address[1]}/index.html?url={url}'
                    f'&seconds={args.seconds:g}')
            subprocess.run(['node', str(JS / 'picture' / 'shot.js'), page,
                            str(Path(args.output).resolve()), args.chromium], check=True)
            httpd.shutdown()
    finally:
        for child in reversed(children):
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
                try:
                    child.wait(15)
                except subprocess.TimeoutExpired:
                    child.kill()
        lock.close()
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
