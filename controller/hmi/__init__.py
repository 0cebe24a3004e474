"""The operator screen in the browser, served by the cell process (docs/HMI.md).

:mod:`controller.hmi.server` (uvicorn in its own thread, the pump, the clients),
:mod:`controller.hmi.app` (the endpoints), :mod:`controller.hmi.auth` (users,
scrypt hashes, sessions, login limits), :mod:`controller.hmi.frames` (JPEGs);
``static/`` is the page (plain HTML, CSS and JavaScript: no build step, no CDN).
What the screen shows comes from :class:`controller.cell.status.CellStatus`; what it
may do is decided by :mod:`controller.cell.commands`.
"""
