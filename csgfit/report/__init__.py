"""Reporting: pictures of a fit (:mod:`.render`), the self-contained HTML page (:mod:`.html`) and the plain-words
description of each primitive (:mod:`.describe`)."""
