"""Training jobs: specs, the persistent queue, run folders, worker processes and runners."""
