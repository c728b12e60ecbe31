def test_a_config_error_pickles_as_itself() -> None:
    """A worker process (fleet sweep's, or any pool's) raises it; the parent gets it back."""
    import pickle

    from fleet.core.errors import InfeasibleScenarioError

    err = pickle.loads(
        pickle.dumps(InfeasibleScenarioError([("agents[1].start", "outside O")], "s.toml"))
    )
    assert type(err) is InfeasibleScenarioError
    assert err.problems == [("agents[1].start", "outside O")] and err.source == "s.toml"
    assert str(err) == "s.toml: agents[1].start: outside O"
