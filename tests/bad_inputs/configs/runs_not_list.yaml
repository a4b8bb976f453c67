runs: everything
