// Plotly (4.8 MB of script) loaded while a page's first callback is on the server,
// instead of after its answer, when the first graph mounts: dcc.Graph waits on
// window.Plotly when it is a promise. Called by the renderer before each callback request
// (its request_pre hook, set in dashboard/app.py) with the paths of the pages that draw
// graphs; loads once, when the page asked for is one of them.
window.exampcLoadPlotly = function (payload, graphPaths) {
  if (window.Plotly) return;
  var page = (payload.inputs || []).find(function (i) {
    return i.id === "_pages_location" && i.property === "pathname";
  });
  if (!page || graphPaths.indexOf(page.value) === -1) return;
  var config = JSON.parse(document.getElementById("_dash-config").textContent);
  if (!config.serve_locally) return; // dcc loads it from the CDN itself
  window.Plotly = new Promise(function (resolve, reject) {
    var script = document.createElement("script");
    script.src =
      config.requests_pathname_prefix + "_dash-component-suites/plotly/package_data/plotly.min.js";
    script.async = true;
    // plotly.min.js sets window.Plotly to itself when it runs
    script.onload = function () { resolve(window.Plotly); };
    script.onerror = function () {
      window.Plotly = undefined;
      reject(new Error("plotly.js did not load from " + script.src));
    };
    document.head.appendChild(script);
  });
};
