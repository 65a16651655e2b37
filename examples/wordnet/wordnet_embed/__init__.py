"""WordNet noun-hierarchy reconstruction (Nickel and Kiela, NeurIPS 2017, Table 1) on hypgeo, geoopt and Euclidean.

``database`` opens the WordNet 3.0 files with nltk's reader, ``closure`` builds the transitive closures (all nouns,
the mammal subtree), ``metrics`` scores an embedding (reconstruction mean rank and MAP), ``train`` trains one
embedding (resumable), ``report`` keeps ``results.json`` and writes the table and the picture.
"""
