"""Controllers: the Controller protocol and ControlStep record, NARX-MPC (``mpc/``) and baselines."""
