"""Applications for people: the ``gravsnake`` command (``cli.py``), ``make demo`` (``demo.py``),
the paper's figures (``figures.py``) and the plan view (``plan_view.py``). May import every
layer below (ros, core, laws, geometry, robot); nothing imports it.
"""
