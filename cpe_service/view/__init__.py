"""The inspector's live view in a browser (``cpe view``, ``cpe run --view``).

A subscriber of the daemon through :mod:`cpe_service.client` (so it works beside
a daemon on another machine of the zenoh network) that serves one page per probe
and a site page listing every probe alive:

- :mod:`.hub`: what the view knows of each probe, fed by the client's callbacks,
  and the open pages it feeds (on one asyncio loop);
- :mod:`.server`: the aiohttp application (HTTP, WebSocket, downloads, controls);
- :mod:`.security`: who may send controls (loopback by default, a token elsewhere,
  only from a page this view served);
- :mod:`.spool`: the session's poses on disk for the CSV download;
- :mod:`.words`: pose flags and events in words;
- ``static/``: the pages, plain JavaScript and SVG (no build step, nothing from a CDN).

aiohttp is imported inside :mod:`.server`'s functions and this package imports
neither scipy, filterpy nor matplotlib.
"""
