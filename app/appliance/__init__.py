"""The appliance's kiosk session: sway's configuration, the session that runs sway and the kiosk,
and the checks of the two monitors. No Qt here (the Qt side is :mod:`app.ui.two_screens`).

- :mod:`app.appliance.sway`: the window titles and the sway configuration generated from the
  product's configuration (``[devices] ui_output``, ``layer_output``, ``touch_input``).
- :mod:`app.appliance.outputs`: start-up checks of the outputs (layer output present, scale 1,
  mode equal to the layer display's size, refresh known), shared by the kiosk and ``doctor``.
- :mod:`app.appliance.session`: ``bokeh-booth session``, the unit's main process.
"""
