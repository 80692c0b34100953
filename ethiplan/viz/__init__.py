"""Pictures: maps and routes as text (:mod:`ethiplan.viz.text`, :mod:`ethiplan.viz.routes`)
and as matplotlib figures (:mod:`ethiplan.viz.mpl`, optional extra ``plot``)."""
