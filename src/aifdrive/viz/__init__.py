"""Pictures of episodes, drawn on ``aifdrive.world.render`` (never the other way round): ``animation``
(an agent's overlays and episode animations), ``plots`` and ``episode`` (one episode's PNG and GIF),
``figures`` (the paper's figures, from traces) and ``search`` (which episode each figure shows)."""
