"""Evaluation: run methods on held-out scenes through the full mission machinery and the
SITL, in parallel processes, and write a results folder (Table I, episodes, plots).

``i2s-flight eval door --seeds A-B --methods oracle,rtvs-final,cam-axis,ip2p:DIR --out DIR``
``i2s-flight eval reach --seeds A-B --tasks all --methods oracle,rtvs-final,cam-axis --out DIR``
"""
