"""The recipes: thin command lines over the package, one job each, installed as ``pebc_torchrl.recipes`` and as
console scripts (``pebc-train``, ``pebc-build-dataset``, ``pebc-relabel``, ``pebc-evaluate``, ``pebc-export``,
``pebc-plot``, ``pebc-quickstart``; ``python -m pebc_torchrl`` lists them). From a clone, ``python recipes/<job>.py``
runs the same code."""
