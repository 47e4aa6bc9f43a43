"""Safety (layer 3 of dualtrain): the predictive QP filter, the RMSE budget guard, the input
watchdog and scripted validation.  Built on :mod:`shared_control`; nothing here yet — the
safety work fills this package (see the project's issues)."""
