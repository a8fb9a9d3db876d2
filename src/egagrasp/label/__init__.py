"""``egagrasp label``: label grasps of a frame folder in the browser, with the model's
suggestions (:mod:`egagrasp.label.app` the web app, :mod:`egagrasp.label.store` the files and
the checks of every request, ``static/index.html`` the page; user guide docs/labelling.md).

Nothing is imported here, so the CLI stays light until the command runs.
"""
