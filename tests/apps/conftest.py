"""The browser tests' fixtures (tests/apps/_browser.py), for every test module here: Chromium
(``browser``, one a module), the demo's files (``demo_dir``), an editor server on them
(``editor``), a page on it (``page``) and a page on an editor with nothing open
(``blank_page``). A module's own fixture of the same name takes precedence."""

from __future__ import annotations

from _browser import blank_page, browser, demo_dir, editor, page  # noqa: F401 - fixtures
