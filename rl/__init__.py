"""The agent (layer 4 of dualtrain) and the ``dualtrain`` command line.

The Gymnasium environment, DDPG, training and regulation arrive with the agent
work; today this package holds the command line (:mod:`rl.cli`).
"""
