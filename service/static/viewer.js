// gtp viewer: draws the plotly figure embedded in the page as JSON (script#figure) into div#plot.
"use strict";
(function () {
  const figure = JSON.parse(document.getElementById("figure").textContent);
  const config = { responsive: true, displaylogo: false };
  Plotly.newPlot("plot", figure.data, figure.layout, config).then(function () {
    document.body.dataset.drawn = String(figure.data.length);
  });
})();
