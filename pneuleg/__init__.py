"""pneuleg's application layer: the command line, its commands, reports and figures, and the
firmware export. It sits on top of everything else and nothing below imports it:

    pneuleg_jax (model core) <- data (rig logs, sensors, files) <- identify, tune,
    pneuleg.firmware <- pneuleg.cli, pneuleg.commands, pneuleg.plots

(``python -m bench.imports`` checks it.)
"""
