"""One module per dashboard panel. Each defines a ``Panel`` subclass with ``build()`` (create the
viser handles, called inside its tab) and ``render()`` (copy the model's state into the handles,
called by the app's render loop). Callbacks only call model methods, which mark panels dirty."""
