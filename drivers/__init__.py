"""Driver services and their backends: base, arms, audio.

Each backend implements a Protocol of ``roomhear_svc.contracts``; the ``sim``
backends act on the simulated world, the others on hardware.
"""
