"""`mavtool campaign`: Monte Carlo robustness maps and gain tuning over many in-process flights, on Dask.

    spec.py         SPEC.toml -> CampaignSpec (errors name the key), sampling, seeds, the flight plan
    controllers.py  the controller names -> FC_CTRL / fixed parameters / tuned parameters (one table)
    flight.py       FlightSpec and fly(): the only place that knows how a flight is flown
    runner.py       Dask (embedded LocalCluster or --scheduler), batches, progress
    results.py      parquet parts as flights finish (resume), results.parquet, summary.json
    report.py       report.html: robustness maps, histograms, the worst flights with replay commands
    tune.py         Optuna over a controller's parameters -> best_params.toml
    trace.py        an in-process flight's trace as a pandas DataFrame or CSV
    api.py, cli.py  the commands

Nothing is imported here: ``mavtool`` stays light until a campaign command runs (docs/CAMPAIGNS.md).
"""
