# Offline `dvc plots`: DVC's default HTML template loads vega from a CDN and renders blank without
# network access. `make -C dvc_plots vendor` fetches the same versions through npm (the ordinary
# registry client) into dvc_plots/vendor/ (not committed); `make -C dvc_plots show` renders
# dvc_plots/index.html with the offline template.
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

show: vendor
	cd .. && $(DVC) plots show --html-template dvc_plots/offline.html -o dvc_plots

clean:
	rm -rf $(VENDOR) index.html static
