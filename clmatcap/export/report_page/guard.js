// First thing in <head>: catch every error and console.error before anything else runs.
window.__errors=[];
window.addEventListener('error',function(e){var t=e.target;
 window.__errors.push(t&&t.tagName?('resource '+t.tagName+' '+(t.src||t.href)):String(e.message));},true);
(function(){var ce=console.error;console.error=function(){window.__errors.push(
 Array.prototype.map.call(arguments,String).join(' '));return ce.apply(console,arguments);};})();
