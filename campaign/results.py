"""The files of a finished campaign: summary.json, metric figures, worst-case traces."""

from __future__ import annotations

from pathlib import Path

from calib.errors import CalibError

__all__ = ["write_outputs"]


def write_outputs(spec, run, outdir, n_variants, label, plots=True) -> dict:
    """Write summary.json, the plots and the worst-case traces of a finished campaign.

    Parameters
    ----------
    spec : campaign.chunk.CampaignSpec
    run : campaign.runner.CampaignRun
    outdir : path-like
        The campaign's output folder; nothing is written when one of the
        files would replace a file the tool did not write (``CalibError``).
    n_variants : int
    label : str
        Where the map came from (``summary.json``'s ``campaign.source``).
    plots : bool
        Also the metric figures and the worst cases' traces.

    Returns
    -------
    dict
        The summary.

    Raises
    ------
    CalibError
        A file of the results would replace a file the tool did not write
        (nothing written), or a folder cannot be written: one line saying
        what is left (``campaign.json``, the chunks in ``variants/``, the
        files written before the failure) and what is not written.
    """
    from campaign.plots import metric_figures_png, worst_case_outputs
    from campaign.runner import campaign_key
    from campaign.summary import summarize, summary_json
    from codegen.files import check_output_dir, foreign_files, write_files_atomic

    summary = summarize(spec, run.files, n_variants)
    key = campaign_key(spec, run.plan[0].stop - run.plan[0].start)
    campaign = {"source": label, **key, "variants": n_variants, "chunks": len(run.plan),
                "files": "variants/part-*.parquet"}
    files = {"summary.json": summary_json(campaign, summary)}
    if plots:
        files.update(metric_figures_png(spec, run.files))
        files.update(worst_case_outputs(spec, summary))
    by_dir: dict = {}
    for name, data in files.items():
        d, _, base = name.rpartition("/")
        by_dir.setdefault(d, {})[base] = data
    groups = [(check_output_dir(Path(outdir) / d if d else Path(outdir)), group) for d, group in sorted(by_dir.items())]
    foreign = [line for folder, group in groups for line in foreign_files(folder, group)]
    if foreign:  # before any folder is written, so the results are all new or all old
        raise CalibError(foreign)
    labels = [", ".join(sorted(group)) if not d else f"{d}/" for d, group in sorted(by_dir.items())]
    done = 0
    try:
        for folder, group in groups:
            write_files_atomic(folder, group)
            done += 1
    except OSError as exc:
        # The chunks stay (they are the campaign's state), and the groups written before the failure.
        left = [f"campaign.json, variants/ ({len(run.files)} chunk files: the same command resumes from them)",
                *labels[:done]]
        raise CalibError(f"{outdir}: cannot write the results ({exc.strerror or exc}); left: {', '.join(left)}; "
                         f"not written: {', '.join(labels[done:])}") from None
    return summary
