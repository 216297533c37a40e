// clmatcap-material.js: a three.js ShaderMaterial that shades with a MatCap
// decomposition through clmatcap.glsl, as `clmatcap render` does.
//
//   import * as THREE from 'three';
//   import { loadClmatcap } from './clmatcap-material.js';
//   const material = await loadClmatcap('demo.web.json');   // files of `clmatcap export-web`
//   mesh.material = material;
//   material.uniforms.clmRotation.value[0].copy(q);          // light rotation of the low component
//
// The normal is the view-space normal (normalMatrix * normal), so the light
// follows the view as a MatCap does; rotate it with clmRotation.  The material
// writes linear light through three.js's colour-space conversion
// (renderer.outputColorSpace, sRGB by default).  Needs WebGL2 (GLSL3).
import * as THREE from 'three';
import { EXRLoader } from 'three/addons/loaders/EXRLoader.js';

const VERTEX = /* glsl */ `
out vec3 vClmNormal;
void main() {
    vClmNormal = normalize(normalMatrix * normal);
    gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0);
}`;

const FRAGMENT_MAIN = /* glsl */ `
in vec3 vClmNormal;
layout(location = 0) out highp vec4 clmFragColor;
#define gl_FragColor clmFragColor
void main() {
    gl_FragColor = vec4(clmatcapShade(normalize(vClmNormal)), 1.0);
    #include <colorspace_fragment>
}`;

/** The uniforms of clmatcap.glsl for a parameters object (NAME.web.json) and two map textures. */
export function clmatcapUniforms(params, maps) {
    const c = [params.components.low, params.components.high];
    return {
        clmMapLow: { value: maps.low },
        clmMapHigh: { value: maps.high },
        clmMu: { value: c.map((x) => x.mu) },
        clmLevel: { value: [0, 0] },
        clmRotation: { value: [new THREE.Matrix3(), new THREE.Matrix3()] },
        clmAlpha0: { value: c.map((x) => new THREE.Vector3(...x.base_color)) },
        clmHsv: { value: [new THREE.Vector3(0, 1, 1), new THREE.Vector3(0, 1, 1)] },
        clmIntensity: { value: [1, 1] },
        clmSilhouette: { value: [new THREE.Vector4(0, 0, 0, 0), new THREE.Vector4(0, 0, 0, 0)] },
        clmEncoded: { value: params.working_space === 'encoded' },
    };
}

/** A ShaderMaterial from the GLSL text, the parameters and the two map textures. */
export function createClmatcapMaterial(glsl, params, maps) {
    for (const t of [maps.low, maps.high]) {
        // The shader filters itself (texelFetch): no mipmaps, no filtering, no flip.
        t.minFilter = THREE.NearestFilter;
        t.magFilter = THREE.NearestFilter;
        t.generateMipmaps = false;
        t.colorSpace = THREE.NoColorSpace;
        t.needsUpdate = true;
    }
    return new THREE.ShaderMaterial({
        glslVersion: THREE.GLSL3,
        uniforms: clmatcapUniforms(params, maps),
        vertexShader: VERTEX,
        fragmentShader: glsl + '\n' + FRAGMENT_MAIN,
    });
}

/** Set a component's roughness level k (0 = none) and the µ that goes with it. */
export function setRoughnessLevel(material, params, index, k) {
    const levels = [params.components.low, params.components.high][index].levels;
    const level = Math.max(0, Math.min(levels.length - 1, Math.round(k)));
    material.uniforms.clmLevel.value[index] = level;
    material.uniforms.clmMu.value[index] = levels[level].mu;
}

/** Load NAME.web.json, its two EXR maps and clmatcap.glsl (beside it); resolves to the material. */
export async function loadClmatcap(jsonUrl) {
    const base = new URL(jsonUrl, document.baseURI);
    const params = await (await fetch(base)).json();
    const glsl = await (await fetch(new URL(params.shader.glsl, base))).text();
    const loader = new EXRLoader();
    const [low, high] = await Promise.all(
        ['low', 'high'].map((n) => loader.loadAsync(new URL(params.components[n].map, base).href)),
    );
    const material = createClmatcapMaterial(glsl, params, { low, high });
    material.userData.clmatcap = params;
    return material;
}
