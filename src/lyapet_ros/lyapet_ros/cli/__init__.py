"""The ``lyapet`` command line (:mod:`.main`): its options, outputs and interrupt handling."""
