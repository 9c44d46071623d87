"""Plots and animations; draws on ``aifdrive.world.render``, never the other way round."""
