"""The agent: the LBF controller (:mod:`agent.lbf`, pure math) and its process
(:mod:`agent.node`)."""
