"""Optimal control of the platform with CasADi: the one model of the platform
(:mod:`~cybercarpet.optimal.model`), the model-predictive controller
(:mod:`~cybercarpet.optimal.mpc`) and the offline optimum (:mod:`~cybercarpet.optimal.optimum`).

Importing this package imports CasADi (a second or so); nothing else imports it at start-up.
"""
