"""Files: atomic writes (:mod:`app.io.atomic`) and pictures and arrays written through them
(:mod:`app.io.images`)."""
