

def test_scikit_learn_is_imported_only_when_a_clustering_runs():
    """Its import takes ~1.5 s; evaluation, export and runs that never cluster should not pay it."""
    import subprocess
    import sys

    code = ("import sys, torch; from trama_cli.methods.trama import TramaMethod; "
            "from trama_cli.trama.clustering import TrajectoryClusterer; "
            "assert not any(m.split('.')[0] == 'sklearn' for m in sys.modules), 'imported'; "
            "c = TrajectoryClusterer(n_cl=2, seed=0); c.fit(torch.randn(40, 3)); "
            "assert 'sklearn.cluster' in sys.modules")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
