# Offline `dvc plots`: DVC's default HTML template loads vega from a CDN and renders blank without
# network access. dvc_plots/vendor/ holds the exact versions DVC's template names (BSD-3-Clause, their
# LICENSE files beside them), committed so a fresh machine needs no npm; .dvc/config makes
# dvc_plots/offline.html the default template, so a plain `dvc plots show` (output: dvc_plots/) works.
# `make -C dvc_plots vendor` fetches any that are missing through npm; `make -C dvc_plots show` renders index.html.
VEGA        := vega@5.20.2
VEGA_LITE   := vega-lite@5.2.0
VEGA_EMBED  := vega-embed@6.18.2
DVC         ?= dvc
VENDOR      := vendor

.PHONY: vendor show clean

vendor: $(VENDOR)/vega.min.js $(VENDOR)/vega-lite.min.js $(VENDOR)/vega-embed.min.js

$(VENDOR)/%.min.js:
	mkdir -p $(VENDOR)/.pack
	cd $(VENDOR)/.pack && npm pack --silent $(firstword $(filter $*@%,$(VEGA) $(VEGA_LITE) $(VEGA_EMBED))) >/dev/null
	tar -xzf $(VENDOR)/.pack/$*-*.tgz -C $(VENDOR)/.pack package/build/$*.min.js
	mv $(VENDOR)/.pack/package/build/$*.min.js $@
	rm -rf $(VENDOR)/.pack

show:
	cd .. && $(DVC) plots show -o dvc_plots

clean:
	rm -rf index.html static
