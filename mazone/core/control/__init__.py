"""The scripted drivers' controllers: IDM, MOBIL, right of way, emergency braking, lane keeping,
composed into one batched controller in :mod:`mazone.core.control.scripted`."""
