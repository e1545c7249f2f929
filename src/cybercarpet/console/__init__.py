"""The operator console in the browser: a page that shows the platform, the walker and the
safety system at a glance and sends the operator's commands (docs/console.md).

* :mod:`cybercarpet.console.state`: the frame the page draws, and the loop's publisher (no web
  framework imported: the loop imports it).
* :mod:`cybercarpet.console.server`: the web server, run in its own process beside the loop
  (``python -m cybercarpet.console``, started by ``cybercarpet run --console``) or for a
  replay (``cybercarpet view``).
* :mod:`cybercarpet.console.replay`: frames from a simulation's ``timeseries.csv`` or a log.
* ``static/``: the page (plain HTML/JS/CSS) and uPlot (MIT), shipped with the package.
"""
