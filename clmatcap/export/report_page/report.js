(function(){
var body=document.querySelector('#rows');
document.querySelectorAll('th button[data-key]').forEach(function(b){
 b.addEventListener('click',function(){
  var key=b.dataset.key,dir=b.dataset.dir?(b.dataset.dir==='asc'?'desc':'asc'):(b.dataset.first||'asc');
  document.querySelectorAll('th button').forEach(function(o){delete o.dataset.dir;});
  b.dataset.dir=dir;var sign=dir==='asc'?1:-1;
  var rows=Array.prototype.slice.call(body.rows);
  rows.sort(function(a,c){var x=a.dataset[key],y=c.dataset[key];
   if(key==='name')return sign*x.localeCompare(y);
   if(x===''&&y==='')return 0;if(x==='')return 1;if(y==='')return -1;return sign*(parseFloat(x)-parseFloat(y));});
  var frag=document.createDocumentFragment();rows.forEach(function(r){frag.appendChild(r);});body.appendChild(frag);
 });});
if(location.hash==='#selftest'){
 var imgs=Array.prototype.slice.call(document.images);
 imgs.forEach(function(i){i.loading='eager';});
 var t0=Date.now();
 (function wait(){
  var pending=imgs.filter(function(i){return !i.complete;});
  if(pending.length&&Date.now()-t0<20000){setTimeout(wait,50);return;}
  var broken=imgs.filter(function(i){return !(i.naturalWidth>0);}).map(function(i){return i.getAttribute('src').slice(0,80);});
  var out=document.getElementById('selftest-result');
  var sortBy=document.querySelector('th button[data-key=nuLow]');sortBy.click();
  var sorted=Array.prototype.map.call(body.rows,function(r){return r.dataset.nuLow;});
  var dir=sortBy.dataset.dir,byVerdict=document.querySelector('th button[data-key=verdict]');byVerdict.click();
  var verdicts=Array.prototype.map.call(body.rows,function(r){return r.dataset.verdict;});
  out.textContent=JSON.stringify({images:imgs.length,rows:body.rows.length,broken:broken,
   pending:pending.length,errors:window.__errors,sorted_nu_low:sorted,sort_dir:dir,
   sorted_verdict:verdicts,verdict_dir:byVerdict.dataset.dir});
  out.setAttribute('data-done','1');
 })();
}
})();
