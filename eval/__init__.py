"""eval: detector-in-the-loop evaluation, tables, plots and video (the eval issue builds it; the
shared evaluation of the noise-model env is `train.evaluate`)."""
