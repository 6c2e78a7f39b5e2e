"""Episode files (episode/: model, MCAP writer, reader), the run folder (run_folder.RunWriter, ledger, encoder
processes), the affordance library, waypoints, file-side rotation helpers and atomic writes."""
