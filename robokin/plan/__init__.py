"""Planning the measurement campaign: the poses that identify the parameters best (``poses``)
by D-optimal choice from candidates (``design``)."""
